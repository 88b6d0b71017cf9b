//! Deterministic simulator of the RIMS rig.
