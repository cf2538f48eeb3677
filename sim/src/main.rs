//! `twinspect-sim`: run the simulated vehicle from the command line.

fn main() {}
