// Record where scripts/bootstrap.sh puts the ONNX Runtime library, so the binary finds it at
// run time without ORT_DYLIB_PATH.
fn main() {
    println!("cargo:rerun-if-env-changed=SPADE_DEPS");
    println!("cargo:rerun-if-env-changed=HOME");
    let deps = std::env::var("SPADE_DEPS")
        .ok()
        .or_else(|| std::env::var("HOME").ok().map(|h| format!("{h}/.cache/spade")))
        .unwrap_or_default();
    println!("cargo:rustc-env=SPADE_ORT_BUILD_PATH={deps}/onnxruntime-1.31.1/libonnxruntime.so.1.31.1");
}
