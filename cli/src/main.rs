//! The `3dcrypt` command: every party of privacy-preserving volume rendering.
//!
//! Exit codes: 0 success, 1 failure (a one-line reason on stderr), 2 usage
//! errors and commands not implemented yet.

mod args;
mod bench;
mod cost;
mod demo;
mod demo_net;
mod demo_scale;
mod image_io;
mod input;
mod inspect;
mod load;
mod net;
mod progress;
mod report;
mod servers;
mod verbs;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = match args::Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    // Temporary files in flight are removed on SIGINT/SIGTERM; the servers
    // handle those signals themselves (a graceful shutdown).
    if !matches!(cli.cmd, args::Cmd::Serve { .. } | args::Cmd::Worker { .. })
        && let Err(e) = crypt3d_protocol::fsio::install_signal_cleanup()
    {
        eprintln!("warning: {e}");
    }
    match verbs::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
