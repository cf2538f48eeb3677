//! The `twinspect` binary: parse the command line and hand over to the
//! library. Errors print as one line with their cause chain and exit 1.

use clap::Parser;

fn main() -> std::process::ExitCode {
    match twinspect::cli::Cli::parse().run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
