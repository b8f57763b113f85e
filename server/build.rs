// The pages under `static/` are built into the binary: rebuild it whenever anything there changes (the web
// step adds three.js after a first build), and tell the code what it embedded.
include!("static_digest.rs");

fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../static");
    println!("cargo:rerun-if-changed=../static");
    println!("cargo:rustc-env=PAGES_DIGEST={}", static_digest(&dir));
}
