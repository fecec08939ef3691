//! Embeds the rpath of the libtorch that tch links against, so `sf-rssm` runs without LD_LIBRARY_PATH, and
//! compiles the fused kernels of `csrc/` against that libtorch's headers.
//!
//! The lookup is torch-sys's: with LIBTORCH_USE_PYTORCH=1 the torch package of the Python on PATH (`python` inside
//! a virtual environment, else `python3`; scripts/setup.sh puts the project venv first), else LIBTORCH.
use std::path::PathBuf;
use std::process::Command;

/// libtorch's root folder (with `lib/` and `include/`) and whether it was built with the C++11 string ABI.
fn libtorch() -> Result<(PathBuf, bool), String> {
    if std::env::var_os("LIBTORCH_USE_PYTORCH").is_some() {
        let python = if std::env::var_os("VIRTUAL_ENV").is_some() { "python" } else { "python3" };
        let script = "import os, torch; print(os.path.dirname(torch.__file__)); print(torch._C._GLIBCXX_USE_CXX11_ABI)";
        let out = Command::new(python).args(["-c", script]).output().map_err(|e| format!("{python}: {e}"))?;
        let text = String::from_utf8_lossy(&out.stdout);
        let lines: Vec<&str> = text.lines().collect();
        return match (out.status.success(), lines.as_slice()) {
            (true, [root, abi]) => Ok((PathBuf::from(root.trim()), abi.trim() == "True")),
            _ => Err(format!("{python} could not import torch: {}", String::from_utf8_lossy(&out.stderr))),
        };
    }
    let root = std::env::var("LIBTORCH").map_err(|_| "neither LIBTORCH_USE_PYTORCH nor LIBTORCH is set".to_string())?;
    let cxx11_abi = std::env::var("LIBTORCH_CXX11_ABI").map_or(true, |v| v != "0");
    Ok((PathBuf::from(root), cxx11_abi))
}

fn main() {
    for var in ["LIBTORCH", "LIBTORCH_USE_PYTORCH", "LIBTORCH_CXX11_ABI", "VIRTUAL_ENV", "PATH"] {
        println!("cargo:rerun-if-env-changed={var}");
    }
    println!("cargo:rerun-if-changed=csrc");
    let (root, cxx11_abi) =
        libtorch().unwrap_or_else(|e| panic!("no libtorch to build against ({e}): run through scripts/setup.sh"));
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", root.join("lib").display());
    let build = || {
        let mut b = cc::Build::new();
        b.cpp(true).pic(true).opt_level(3).flag("-std=c++17");
        b.flag(format!("-D_GLIBCXX_USE_CXX11_ABI={}", u8::from(cxx11_abi)));
        b
    };
    // Compiled first: the AVX2 library below holds symbols it uses, and a linker reads the libraries in order.
    build()
        .includes([root.join("include"), root.join("include/torch/csrc/api/include")])
        .flag("-DGLOG_USE_GLOG_EXPORT")
        // at::parallel_for is an OpenMP pragma in libtorch's headers: without -fopenmp it runs on one thread.
        .flag("-fopenmp")
        .warnings(false)
        .files(["csrc/norm_silu.cpp", "csrc/onehot_sample.cpp"])
        .compile("sf_rssm_fused");
    // The AVX2 kernels only: they include no libtorch header, so nothing compiled for AVX2 is shared with code
    // that runs on CPUs without it.
    if std::env::var("CARGO_CFG_TARGET_ARCH").as_deref() == Ok("x86_64") {
        build().file("csrc/norm_silu_avx2.cpp").flag("-mavx2").flag("-mfma").compile("sf_rssm_avx2");
    }
}
