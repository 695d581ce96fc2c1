//! essg-eval: thin entry point; the command lives in the library.
fn main() -> std::process::ExitCode {
    essg_cache::main_with::<essg_eval::EvalArgs>("essg-eval", essg_eval::run)
}
