//! Embeds the rpath of the libtorch that tch links against, so `sf-rssm` runs without LD_LIBRARY_PATH, and
//! compiles the fused kernels of `csrc/` against that libtorch's headers.
//!
//! torch-sys finds libtorch through the Python on PATH when LIBTORCH_USE_PYTORCH=1 (scripts/setup.sh puts
//! the project venv first), or through LIBTORCH; the same lookup gives the folders used here.
use std::path::PathBuf;
use std::process::Command;

/// libtorch's root folder (with `lib/` and `include/`) and whether it was built with the C++11 string ABI.
fn libtorch() -> Option<(PathBuf, bool)> {
    let cxx11 = |default: bool| std::env::var("LIBTORCH_CXX11_ABI").map(|v| v != "0").unwrap_or(default);
    if let Ok(dir) = std::env::var("LIBTORCH") {
        return Some((PathBuf::from(dir), cxx11(true)));
    }
    let python = std::env::var("PYTHON_SYS_EXECUTABLE").unwrap_or_else(|_| "python3".into());
    let script = "import os, torch; print(os.path.dirname(torch.__file__)); print(torch._C._GLIBCXX_USE_CXX11_ABI)";
    let out = Command::new(python).args(["-c", script]).output().ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let mut lines = text.lines();
    let root = PathBuf::from(lines.next()?.trim());
    out.status.success().then(|| (root, cxx11(lines.next() == Some("True"))))
}

fn main() {
    for var in ["LIBTORCH", "LIBTORCH_USE_PYTORCH", "LIBTORCH_CXX11_ABI", "PATH"] {
        println!("cargo:rerun-if-env-changed={var}");
    }
    println!("cargo:rerun-if-changed=csrc");
    let Some((root, cxx11_abi)) = libtorch() else {
        panic!("no libtorch found (no LIBTORCH, and python3 has no torch): run through scripts/setup.sh");
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", root.join("lib").display());
    let build = || {
        let mut b = cc::Build::new();
        b.cpp(true).pic(true).opt_level(3).flag("-std=c++17");
        b.flag(format!("-D_GLIBCXX_USE_CXX11_ABI={}", u8::from(cxx11_abi)));
        b
    };
    // The AVX2 kernels only: they include no libtorch header, so nothing compiled for AVX2 is shared with code
    // that runs on CPUs without it.
    if std::env::var("CARGO_CFG_TARGET_ARCH").as_deref() == Ok("x86_64") {
        build().file("csrc/norm_silu_avx2.cpp").flag("-mavx2").flag("-mfma").compile("sf_rssm_avx2");
    }
    build()
        .includes([root.join("include"), root.join("include/torch/csrc/api/include")])
        .flag("-DGLOG_USE_GLOG_EXPORT")
        // at::parallel_for is an OpenMP pragma in libtorch's headers: without -fopenmp it runs on one thread.
        .flag("-fopenmp")
        .warnings(false)
        .file("csrc/norm_silu.cpp")
        .compile("sf_rssm_fused");
}
