//! `docs/results.md` is generated from the JSON in `docs/results/` by `scripts/results.py`:
//! it must be what the JSON gives (a figure edited by hand, or JSON added without rerunning
//! the script, fails here).

#[test]
fn docs_results_md_is_what_the_measurements_give() {
    let root = env!("CARGO_MANIFEST_DIR");
    let out = std::process::Command::new("python3")
        .arg(format!("{root}/scripts/results.py"))
        .arg("--check")
        .output()
        .expect("python3 runs scripts/results.py");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
