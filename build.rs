//! Build script: compiles `proto/` with protox (no system `protoc` needed) and
//! embeds an rpath to libtorch so the binary finds it without LD_LIBRARY_PATH; links
//! the `alpaca` front binary so that it does not load libtorch.
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/alpaca.proto");
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let fds = protox::compile(["proto/alpaca.proto"], ["proto"])?;
    prost_build::Config::new().compile_fds(fds)?;
    if let Ok(libtorch) = std::env::var("LIBTORCH") {
        let lib = PathBuf::from(libtorch).join("lib");
        let lib = lib.canonicalize().unwrap_or(lib);
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
        // libtorch_cpu finds libcudart/libcupti through its own $ORIGIN rpath.
    }
    // The `alpaca` front binary must not load libtorch (src/main.rs): with the
    // static archives' symbols kept out of its dynamic symbol table, nothing of
    // libtch's C++ (vtables that libtorch also defines) stays alive as a possible
    // interposition, the unused code is collected, and `--as-needed` then drops
    // libtorch_cpu/libc10 from its DT_NEEDED list.
    println!("cargo:rustc-link-arg-bin=alpaca=-Wl,--exclude-libs=ALL");
    Ok(())
}
