//! `deconfound`: the command-line interface of the benchmark harness (docs/design.md §7).
//! Parsing and error reporting live here; each subcommand is a module of `commands`.

mod commands;

use clap::Parser;
use std::io::Write;
use std::process::ExitCode;

/// Training allocates and frees buffers of megabytes at every gradient step; glibc's
/// allocator hands them back to the kernel each time, and the page faults that follow cost
/// a third of a step (measured: 15.5 → 23 recurrent-imitator steps/s with mimalloc).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    // A panic is a bug: report it in one line instead of a trace. The exception is
    // `println!` losing its standard output, which the standard library reports as a
    // panic: a reader that stopped reading (`| head`) wanted no more, and a full disk is
    // the user's to hear of. Writing to stderr here may fail too; a second panic inside
    // the hook would abort the process.
    std::panic::set_hook(Box::new(|info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        let line = match message.strip_prefix("failed printing to stdout: ") {
            Some(cause) if cause.starts_with("Broken pipe") => return,
            Some(cause) => format!("error: cannot write to standard output: {cause}; free space or redirect it"),
            None => format!(
                "error: internal error ({}); please report it",
                info.to_string().replace('\n', " ")
            ),
        };
        let _ = writeln!(std::io::stderr(), "{line}");
    }));
    let cli = match commands::Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return commands::report_usage_error(e),
    };
    // A panic (the hook above has said what it was) ends like any other error, with
    // status 1, not the 101 of an unwound main.
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| commands::run(cli))) {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(e)) => {
            let _ = writeln!(std::io::stderr(), "error: {}", commands::one_line(&format!("{e:#}")));
            ExitCode::FAILURE
        }
        Err(_) => ExitCode::FAILURE,
    }
}
