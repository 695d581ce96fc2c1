//! essg-cache: thin entry point; the commands live in the library.
fn main() -> std::process::ExitCode {
    essg_cache::telemetry_init();
    let cli = <essg_cache::Cli as clap::Parser>::parse();
    match essg_cache::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("essg-cache: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
