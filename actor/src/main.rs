//! essg-actor: thin entry point; the command lives in the library.
fn main() -> std::process::ExitCode {
    essg_proto::cli::main_with::<essg_actor::ActorArgs>("essg-actor", essg_actor::run)
}
