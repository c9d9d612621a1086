// Record where scripts/bootstrap.sh puts the ONNX Runtime and OpenVINO libraries, so the binary finds it at
// run time without ORT_DYLIB_PATH; and compile the default models in models/ into the binary.
fn main() {
    println!("cargo:rerun-if-env-changed=SPADE_DEPS");
    println!("cargo:rerun-if-env-changed=HOME");
    let deps = std::env::var("SPADE_DEPS")
        .ok()
        .or_else(|| std::env::var("HOME").ok().map(|h| format!("{h}/.cache/spade")))
        .unwrap_or_default();
    println!("cargo:rustc-env=SPADE_ORT_BUILD_PATH={deps}/onnxruntime-1.31.1/libonnxruntime.so.1.31.1");
    println!("cargo:rustc-env=SPADE_OPENVINO_BUILD_PATH={deps}/openvino-2026.4.1/lib/libopenvino_c.so.2641");

    // The manifest folder as cargo gives it to this run, not as it was when the script was
    // compiled (`env!`): one build cache serves several checkouts (CI's clone, a working tree),
    // and a script compiled in one of them would embed that checkout's models, or none.
    let manifest = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR for build scripts");
    let models = std::path::Path::new(&manifest).join("../models");
    println!("cargo:rerun-if-changed={}", models.display());
    let mut code = String::new();
    for name in ["frame", "temporal", "aligned"] {
        let p = models.join(format!("{name}.onnx"));
        println!("cargo:rerun-if-changed={}", p.display());
        let konst = name.to_ascii_uppercase();
        if p.is_file() {
            let p = p.canonicalize().unwrap();
            code.push_str(&format!(
                "pub static {konst}: Option<&[u8]> = Some(include_bytes!({:?}));\n",
                p.display().to_string()
            ));
        } else {
            code.push_str(&format!("pub static {konst}: Option<&[u8]> = None;\n"));
        }
    }
    let out = std::path::Path::new(&std::env::var("OUT_DIR").unwrap()).join("embedded.rs");
    std::fs::write(out, code).unwrap();
}
