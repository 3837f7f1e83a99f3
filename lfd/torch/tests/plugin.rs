//! The built plugin, opened as `suture_lfd::torch` opens it: by `dlopen` from beside the test
//! binary (`cargo test` builds the shared library into `target/<profile>/deps/`, which is also
//! where the other crates' tests and the `suture` binary find it).
#![cfg(feature = "torch")]
#![allow(unsafe_code, clippy::unwrap_used, clippy::expect_used)]

use std::ffi::c_void;

use suture_lfd::torch_abi::{self as abi, ErrorBuf, Status};

fn open() -> (libloading::Library, &'static abi::Api) {
    let exe = std::env::current_exe().unwrap();
    let file = format!(
        "{}{}{}",
        std::env::consts::DLL_PREFIX,
        abi::PLUGIN_STEM,
        std::env::consts::DLL_SUFFIX
    );
    let path = exe.parent().unwrap().join(file);
    // SAFETY: the plugin this crate builds; its initialisers are libtorch's.
    let lib = unsafe { libloading::Library::new(&path) }.expect("the plugin opens");
    // SAFETY: the entry point's type is the ABI's.
    let entry = unsafe { lib.get::<abi::EntryFn>(abi::ENTRY_SYMBOL) }.expect("entry point");
    // SAFETY: a static table, alive while `lib` is (leaked below with it).
    let api = unsafe { &*entry() };
    (lib, api)
}

#[test]
fn the_plugin_speaks_this_abi_and_reports_a_bad_module_as_text() {
    let (lib, api) = open();
    assert_eq!(api.abi_version, abi::ABI_VERSION);
    // SAFETY: no pointers.
    assert!(unsafe { (api.num_threads)() } >= 1);

    let tmp = std::env::temp_dir().join(format!("suture-torch-abi-{}.pt", std::process::id()));
    std::fs::write(&tmp, b"not a zip").unwrap();
    let path = tmp.to_str().unwrap();
    let mut text = vec![0u8; 16];
    let mut err = ErrorBuf {
        ptr: text.as_mut_ptr(),
        cap: text.len(),
        len: 0,
    };
    let mut module: *mut c_void = std::ptr::null_mut();
    // SAFETY: `path` has `len` bytes; `module` and `err` are writable.
    let status = unsafe { (api.load)(path.as_ptr(), path.len(), &mut module, &mut err) };
    std::fs::remove_file(&tmp).unwrap();
    assert_eq!(status, Status::Error);
    assert!(module.is_null());
    // Cut to the caller's 16 bytes.
    assert_eq!(err.len, 16);
    assert_eq!(&text[..], b"libtorch could n");
    drop(lib);
}
