//! essg-eval: thin entry point; the command lives in the library.
fn main() -> std::process::ExitCode {
    essg_proto::cli::main_with::<essg_eval::EvalArgs>("essg-eval", essg_eval::run)
}
