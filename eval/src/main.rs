//! essg-eval: thin entry point; the command lives in the library.
fn main() -> std::process::ExitCode {
    essg_cache::telemetry_init();
    let args = <essg_eval::EvalArgs as clap::Parser>::parse();
    match essg_eval::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("essg-eval: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
