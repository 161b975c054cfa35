//! The `3dcrypt` command.
//!
//! Not implemented yet beyond this message: the parties' verbs and `demo`
//! arrive with the cli issue. Until then it says so and exits with status 2.

use std::process::ExitCode;

fn main() -> ExitCode {
    let arg = std::env::args().nth(1);
    eprintln!(
        "3dcrypt {}: {} is not implemented yet (the command-line tool is still being built; \
         see the README for what works today)",
        env!("CARGO_PKG_VERSION"),
        arg.map_or_else(|| "this command".to_owned(), |a| format!("`{a}`")),
    );
    ExitCode::from(2)
}
