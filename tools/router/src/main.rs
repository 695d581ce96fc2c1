//! essg-router: thin entry point; the router lives in the library.
fn main() -> std::process::ExitCode {
    essg_proto::cli::main_with::<essg_router::RouterArgs>("essg-router", essg_router::run)
}
