//! With the `torch` feature, embed an rpath to libtorch (`$LIBTORCH/lib`) in the plugin, so it
//! opens without LD_LIBRARY_PATH (SPEC §9; the Makefile sets LIBTORCH to its cached copy). The
//! plugin is the only file that links libtorch.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if std::env::var_os("CARGO_FEATURE_TORCH").is_some()
        && let Some(libtorch) = std::env::var_os("LIBTORCH")
    {
        let lib = std::path::Path::new(&libtorch).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
