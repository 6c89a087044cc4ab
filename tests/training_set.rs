//! The training set's pose mix: `builtin_share` poses that fraction of the bodies from the
//! built-in motions and the rest from the other sources, so many motion-capture clips do not
//! dilute the built-in poses.

use deformstream::body::{motion, BodyModel};
use deformstream::synth::shapes::{write_training_set, PoseSource, TrainingSpec};
use deformstream::synth::SensorPreset;

fn builtin_samples(share: Option<f32>, count: usize) -> usize {
    let model = BodyModel::load_default().unwrap();
    let mut sources: Vec<PoseSource> = motion::BUILTIN_NAMES
        .iter()
        .map(|n| PoseSource {
            name: n.to_string(),
            motion: motion::builtin(n).unwrap(),
        })
        .collect();
    // Nine stand-ins for motion-capture clips (any name that is not a built-in's).
    for i in 0..9 {
        sources.push(PoseSource {
            name: format!("clip_{i}.bvh"),
            motion: motion::builtin("twist").unwrap(),
        });
    }
    let dir = tempfile::tempdir().unwrap();
    let spec = TrainingSpec {
        sensor: SensorPreset::by_name("kinect-v1-qvga").unwrap(),
        full_points: 64,
        scan_points: 64,
        builtin_share: share,
        ..TrainingSpec::new(count, 5)
    };
    let meta = write_training_set(dir.path(), &spec, &model, &sources, &|| {}).unwrap();
    meta.samples
        .iter()
        .filter(|s| {
            // A sample names its source as `name#frame`.
            let name = s.source.split('#').next().unwrap_or("");
            motion::BUILTIN_NAMES.contains(&name)
        })
        .count()
}

#[test]
fn the_builtin_share_sets_the_fraction_of_bodies_in_builtin_poses() {
    let n = 60;
    // Drawn alike, the 4 built-ins of 13 sources pose about 31 % (18 of 60).
    let alike = builtin_samples(None, n);
    assert!((8..=30).contains(&alike), "{alike} of {n}");
    assert_eq!(builtin_samples(Some(0.0), n), 0);
    assert_eq!(builtin_samples(Some(1.0), n), n);
    // A half: 30 ± 3.9 (one σ) of 60.
    let half = builtin_samples(Some(0.5), n);
    assert!((18..=42).contains(&half), "{half} of {n}");
}
