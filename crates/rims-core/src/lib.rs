#![doc = include_str!("../README.md")]

pub mod allan;
pub mod calib;
pub mod clock;
pub mod filter;
pub mod frames;
pub mod nav;
pub mod protocol;
pub mod sample;
pub mod setup;
pub mod time;
