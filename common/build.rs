fn main() {
    // The workspace root, so binaries find what scripts/setup.sh fetched from any directory.
    let manifest = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default();
    let ws = std::path::Path::new(&manifest)
        .parent()
        .map(|p| p.display().to_string());
    if let Some(ws) = ws {
        println!("cargo:rustc-env=WARPZONE_WORKSPACE_DIR={ws}");
    }
}
