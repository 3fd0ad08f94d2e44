//! `include/slod.h` is what cbindgen makes of `capi/src/lib.rs` now: CI fails on a stale
//! header. `SLOD_BLESS=1` writes the fresh one instead.

#[test]
fn the_checked_in_header_is_current() {
    let crate_dir = env!("CARGO_MANIFEST_DIR");
    let config = cbindgen::Config::from_file(format!("{crate_dir}/cbindgen.toml")).unwrap();
    let mut fresh = Vec::new();
    cbindgen::Builder::new()
        .with_crate(crate_dir)
        .with_config(config)
        .generate()
        .expect("cbindgen reads the crate")
        .write(&mut fresh);
    let path = format!("{crate_dir}/../include/slod.h");
    if std::env::var_os("SLOD_BLESS").is_some() {
        std::fs::write(&path, &fresh).unwrap();
    }
    let checked_in = std::fs::read(&path).unwrap_or_default();
    assert!(
        checked_in == fresh,
        "include/slod.h is stale: regenerate with SLOD_BLESS=1 cargo test --release -p slod-capi --test header"
    );
}
