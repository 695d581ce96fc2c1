//! Gives this crate's binaries, tests and benches an rpath to libtorch, so they run without
//! LD_LIBRARY_PATH (torch-sys publishes its library folder as DEP_TCH_LIBTORCH_LIB).
fn main() {
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath={dir}");
    }
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
}
