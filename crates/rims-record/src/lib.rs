//! The RIMS recording format.
