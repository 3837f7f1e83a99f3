//! This crate's tests and doctests link `suture-lfd` (the blend), which links libtorch when the
//! workspace is built with its `torch` feature (`make test` does): embed the rpath to
//! `$LIBTORCH/lib` then too, as `lfd/build.rs` does for its own binaries, so they run without
//! LD_LIBRARY_PATH. Without LIBTORCH nothing is added.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Some(libtorch) = std::env::var_os("LIBTORCH") {
        let lib = std::path::Path::new(&libtorch).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}
