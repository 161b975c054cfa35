//! The `3dcrypt` command: every party of privacy-preserving volume rendering.
//!
//! Exit codes: 0 success, 1 failure (a one-line reason on stderr), 2 usage
//! errors and commands not implemented yet.

mod args;
mod bench;
mod config;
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

use clap::{CommandFactory, FromArgMatches};

/// `--version` in full: this build and the format versions it reads and
/// writes.
fn long_version() -> String {
    use crypt3d_protocol::container::{self, Kind};
    format!(
        "{}\nvolume files: 3DCRYPTV {}.{} (reads major {})\nkey and state files: 3DCKEY \
         version {} ({} for user keys, {} for viewer keys; KEYS.md)\nmessages between the \
         parties: version {} (MESSAGES.md)",
        env!("CARGO_PKG_VERSION"),
        crypt3d_format::MAJOR,
        crypt3d_format::MINOR,
        crypt3d_format::MAJOR,
        container::VERSION,
        Kind::UserKeys.version(),
        crypt3d_viewer::keyfile::VERSION,
        crypt3d_render::messages::MESSAGE_VERSION,
    )
}

/// The command line, `--version` telling the formats too.
fn try_parse() -> Result<args::Cli, clap::Error> {
    // Made once per run: a 'static string for clap.
    let long: &'static str = Box::leak(long_version().into_boxed_str());
    let cmd = args::Cli::command().long_version(long);
    let argv = config::expand(&cmd, std::env::args_os().collect())?;
    let m = cmd.try_get_matches_from(argv)?;
    args::Cli::from_arg_matches(&m)
}

fn main() -> ExitCode {
    let cli = match try_parse() {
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
