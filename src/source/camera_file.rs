//! Camera files: `camera.toml` (a [`CameraConfig`] in TOML) and Open3D's pinhole JSON
//! (`{"width", "height", "intrinsic_matrix": [9, column-major]}`, depth assumed in mm).

use crate::camera::{CameraConfig, Intrinsics};
use crate::source::SourceError;
use std::path::Path;

/// The file name a recording may carry its camera in.
pub const CAMERA_FILE: &str = "camera.toml";

/// Loads and validates a camera file (`.json` is read as Open3D intrinsics, anything else
/// as `camera.toml`). An empty `name` becomes the file's path.
pub fn load_camera_file(path: &Path) -> Result<CameraConfig, SourceError> {
    let text = std::fs::read_to_string(path).map_err(|e| SourceError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    let is_json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let mut cam = if is_json {
        parse_open3d_json(&text, path)?
    } else {
        toml::from_str::<CameraConfig>(&text).map_err(|e| SourceError::Parse {
            path: path.to_path_buf(),
            line: e.span().map_or(0, |s| text[..s.start.min(text.len())].lines().count().max(1)),
            message: format!(
                "expected a camera (name, width, height, fx, fy, cx, cy, depth_scale_per_metre): {}",
                e.message()
            ),
        })?
    };
    if cam.name.is_empty() {
        cam.name = path.display().to_string();
    }
    validate_camera(&cam, path)?;
    Ok(cam)
}

fn parse_open3d_json(text: &str, path: &Path) -> Result<CameraConfig, SourceError> {
    #[derive(serde::Deserialize)]
    struct Open3d {
        width: u32,
        height: u32,
        intrinsic_matrix: [f32; 9],
    }
    let j: Open3d = serde_json::from_str(text).map_err(|e| SourceError::Parse {
        path: path.to_path_buf(),
        line: e.line(),
        message: format!(
            "expected Open3D pinhole intrinsics (width, height, intrinsic_matrix[9]): {e}"
        ),
    })?;
    let m = j.intrinsic_matrix;
    Ok(CameraConfig {
        name: String::new(),
        intrinsics: Intrinsics {
            width: j.width,
            height: j.height,
            fx: m[0],
            fy: m[4],
            cx: m[6],
            cy: m[7],
        },
        depth_scale_per_metre: 1000.0,
    })
}

/// Refuses cameras that would make back-projection meaningless.
pub fn validate_camera(cam: &CameraConfig, path: &Path) -> Result<(), SourceError> {
    let i = &cam.intrinsics;
    let problem = if i.width == 0 || i.height == 0 || i.width > 16384 || i.height > 16384 {
        Some(format!(
            "a non-zero image size of at most 16384 a side, got {}×{}",
            i.width, i.height
        ))
    } else if !(i.fx.is_finite() && i.fy.is_finite() && i.fx > 0.0 && i.fy > 0.0) {
        Some(format!(
            "positive focal lengths, got fx={} fy={}",
            i.fx, i.fy
        ))
    } else if !(i.cx.is_finite() && i.cy.is_finite()) {
        Some(format!(
            "a finite principal point, got cx={} cy={}",
            i.cx, i.cy
        ))
    } else if !(cam.depth_scale_per_metre.is_finite() && cam.depth_scale_per_metre > 0.0) {
        Some(format!(
            "a positive depth_scale_per_metre, got {}",
            cam.depth_scale_per_metre
        ))
    } else {
        None
    };
    match problem {
        Some(message) => Err(SourceError::Parse {
            path: path.to_path_buf(),
            line: 0,
            message: format!("camera needs {message}"),
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_with_integer_numbers_and_json_both_load() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camera.toml");
        std::fs::write(
            &p,
            "width = 512\nheight = 424\nfx = 365\nfy = 365.5\ncx = 256\ncy = 208\ndepth_scale_per_metre = 1000\n",
        )
        .unwrap();
        let cam = load_camera_file(&p).unwrap();
        assert_eq!((cam.intrinsics.width, cam.intrinsics.fy), (512, 365.5));
        assert_eq!(cam.name, p.display().to_string());

        let j = dir.path().join("intr.json");
        std::fs::write(
            &j,
            r#"{"width":640,"height":480,"intrinsic_matrix":[525,0,0,0,525,0,319.5,239.5,1]}"#,
        )
        .unwrap();
        let cam = load_camera_file(&j).unwrap();
        assert_eq!(cam.intrinsics, Intrinsics::KINECT_V1);
    }

    #[test]
    fn bad_camera_files_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camera.toml");
        std::fs::write(&p, "width = 640\nheight = 480\nfx = 525\n").unwrap();
        let err = load_camera_file(&p).unwrap_err();
        assert!(matches!(err, SourceError::Parse { .. }));
        assert!(err.to_string().contains("camera.toml"), "{err}");
        std::fs::write(&p, "width = 640\nheight = 0\nfx = 525\nfy = 525\ncx = 1\ncy = 1\ndepth_scale_per_metre = 1000\n").unwrap();
        assert!(load_camera_file(&p)
            .unwrap_err()
            .to_string()
            .contains("non-zero image size"));
    }
}
