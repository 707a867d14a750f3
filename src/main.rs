//! `deconfound`: the command-line interface of the benchmark harness (docs/design.md §7).
//! Parsing and error reporting live here; each subcommand is a module of `commands`.

mod commands;

use clap::Parser;
use std::process::ExitCode;

/// Training allocates and frees buffers of megabytes at every gradient step; glibc's
/// allocator hands them back to the kernel each time, and the page faults that follow cost
/// a third of a step (measured: 15.5 → 23 recurrent-imitator steps/s with mimalloc).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    // A panic is a bug: report it in one line instead of a trace.
    std::panic::set_hook(Box::new(|info| {
        let text = info.to_string().replace('\n', " ");
        eprintln!("error: internal error ({text}); please report it");
    }));
    let cli = match commands::Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return commands::report_usage_error(e),
    };
    match commands::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", commands::one_line(&format!("{e:#}")));
            ExitCode::FAILURE
        }
    }
}
