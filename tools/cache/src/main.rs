//! essg-cache: thin entry point; the command lives in the library.
fn main() -> std::process::ExitCode {
    essg_proto::cli::main_with::<essg_cache::Cli>("essg-cache", essg_cache::run)
}
