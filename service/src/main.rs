//! The `tandem` command-line tool: glue between arguments, files and the planning core.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    cli::init_tracing();
    match cli::run() {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
