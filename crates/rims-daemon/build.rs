//! Gives the daemon a lower bound on the current date (`RIMS_BUILD_UNIX_S`), so a wall clock
//! before it is known to be wrong: `SOURCE_DATE_EPOCH` for reproducible builds, else the
//! time this script first ran.

use std::time::{SystemTime, UNIX_EPOCH};

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=SOURCE_DATE_EPOCH");
    let unix_s = std::env::var("SOURCE_DATE_EPOCH")
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
        .unwrap_or_else(|| {
            SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_secs())
        });
    println!("cargo:rustc-env=RIMS_BUILD_UNIX_S={unix_s}");
}
