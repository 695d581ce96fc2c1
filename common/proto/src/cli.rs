//! The body of every essg binary's `main`: tracing first (`RUST_LOG`, default `info`, on
//! standard error), the kill points of the fault-injection tests (`essg_sim::durable`), then
//! argument parsing, the library's `run`, and the error chain printed once with exit code 1.

use clap::Parser;

/// Starts tracing (`RUST_LOG`, default `info`) on standard error, with colours only when it
/// is a terminal (plain text in redirected logs).
pub fn telemetry_init() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

/// Runs `run` on the parsed arguments: exit code 0, or the error chain and 1.
pub fn main_with<A: Parser>(name: &str, run: fn(A) -> anyhow::Result<()>) -> std::process::ExitCode {
    telemetry_init();
    if let Err(e) = essg_sim::durable::check_env() {
        eprintln!("{name}: error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    match run(A::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{name}: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
