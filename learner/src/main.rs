//! essg-learner: thin entry point; the command lives in the library.
fn main() -> std::process::ExitCode {
    essg_proto::cli::main_with::<essg_learner::LearnerArgs>("essg-learner", essg_learner::run)
}
