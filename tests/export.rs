//! `run --export DIR`: the files other tools read, checked by an independent reader
//! (`scripts/check_export.py`, numpy alone) and against bad input (a corrupt frame, an
//! earlier export in the way).

mod common;

use common::{arms_with_a_corrupt_frame, deformstream, project_python, run_check, succeed};

#[test]
fn an_export_holds_every_frame_and_numpy_reads_maps_that_match_their_templates() {
    let tmp = tempfile::tempdir().unwrap();
    let (rec, bad) = arms_with_a_corrupt_frame(tmp.path());

    let dir = tmp.path().join("export");
    let rec_s = rec.to_str().unwrap();
    let dir_s = dir.to_str().unwrap();
    let run = ["run", rec_s, "--frames", "4", "--viewer", "none"];
    let out = succeed(&[&run[..], &["--export", dir_s]].concat());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("exported"), "{stderr}");

    let text = std::fs::read_to_string(dir.join("frames.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let skipped: Vec<_> = lines
        .iter()
        .filter(|l| l.get("skipped").is_some())
        .collect();
    assert_eq!(skipped.len(), 1, "one skipped frame: {text}");
    assert!(skipped[0]["name"].as_str().unwrap().contains(&bad));
    let registered: Vec<_> = lines.iter().filter(|l| l["files"].is_object()).collect();
    // `--frames 4` counts the skipped frame: three frames registered.
    assert_eq!(
        registered.len(),
        3,
        "every processed frame registered: {text}"
    );
    assert_eq!(registered[0]["state"], "Cold");
    for l in &registered {
        for key in ["template", "scan_map"] {
            let f = dir.join(l["files"][key].as_str().unwrap());
            assert!(f.is_file(), "{} is missing", f.display());
        }
        assert_eq!(l["latent"].as_array().unwrap().len(), 64);
    }

    // An earlier export is not overwritten.
    let again = deformstream(&[&run[..], &["--export", dir_s]].concat());
    assert!(!again.status.success());
    let msg = String::from_utf8_lossy(&again.stderr);
    assert!(msg.contains("frames.jsonl") && msg.contains(dir_s), "{msg}");
    assert_eq!(
        std::fs::read_to_string(dir.join("frames.jsonl")).unwrap(),
        text
    );

    let Some(python) = project_python() else {
        return;
    };
    let (ok, report) = run_check(&python, "check_export.py", &[dir_s]);
    eprintln!("{report}");
    assert!(
        ok && report.contains("export ok: 3 registered frames"),
        "{report}"
    );

    // The reader is a check that can fail: a scan map whose distances are off by 5 cm.
    let map = dir.join(registered[1]["files"]["scan_map"].as_str().unwrap());
    let mut bytes = std::fs::read(&map).unwrap();
    let header = 10 + u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let record = 3 * 4 + 4 + 4 + 3 * 4 + 4;
    for r in (header..bytes.len()).step_by(record) {
        let d = r + record - 4;
        let v = f32::from_le_bytes(bytes[d..d + 4].try_into().unwrap()) + 0.05;
        bytes[d..d + 4].copy_from_slice(&v.to_le_bytes());
    }
    std::fs::write(&map, bytes).unwrap();
    let (ok, report) = run_check(&python, "check_export.py", &[dir_s]);
    assert!(!ok && report.contains("off the PLY's surface"), "{report}");
}
