//! essg-learner: thin entry point; the training run lives in the library.
fn main() -> std::process::ExitCode {
    essg_cache::telemetry_init();
    let args = <essg_learner::LearnerArgs as clap::Parser>::parse();
    match essg_learner::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("essg-learner: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
