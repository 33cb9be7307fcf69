// Shared by the build scripts of the crates that link libtorch (`include!`d, not a module):
// gives their binaries and tests an rpath to libtorch, so they run without LD_LIBRARY_PATH,
// and with the `cuda` feature keeps libtorch_cuda linked (the linker drops it with
// --as-needed and CUDA is then never seen: DESIGN.md engine notes).

fn link_libtorch() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
        if std::env::var_os("CARGO_FEATURE_CUDA").is_some()
            && std::path::Path::new(&lib).join("libtorch_cuda.so").exists()
        {
            println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
            println!("cargo:rustc-link-arg=-ltorch_cuda");
            println!("cargo:rustc-link-arg=-Wl,--as-needed");
        }
    }
}
