//! `deformstream body`: build and inspect the body asset.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use deformstream::body::build::{build_asset, BuildOptions, BuildStage};
use deformstream::body::decimate::DecimateOptions;
use deformstream::body::{motion, BodyModel, ShapeParams};
use indicatif::{ProgressBar, ProgressStyle};

/// File name of the asset inside the output folder.
const ASSET_FILE: &str = "body.safetensors.gz";

/// Arguments of `deformstream body`.
#[derive(Args, Debug)]
pub struct BodyArgs {
    #[command(subcommand)]
    command: BodyCommand,
}

#[derive(Subcommand, Debug)]
enum BodyCommand {
    /// Build the body asset (mesh, rig, skin weights, shape targets, part labels, decimated
    /// registration template) from the MakeHuman / MPFB2 data.
    ///
    /// Output: <OUT>/body.safetensors.gz (gzip-wrapped safetensors; the format is documented in
    /// the `deformstream::body::asset` module). Building twice from the same data gives the
    /// same bytes.
    Build {
        /// The MakeHuman data folder (base.obj, mesh_metadata/, rigs/, targets/macrodetails/).
        #[arg(long, value_name = "DIR", default_value = "../shared/data/makehuman")]
        makehuman: PathBuf,
        /// Output folder.
        #[arg(long, value_name = "DIR", default_value = "assets/body")]
        out: PathBuf,
        /// Vertices of the decimated registration template.
        #[arg(long, default_value_t = DecimateOptions::default().target_vertices)]
        template_vertices: usize,
    },
    /// Write a shaped, posed body (or the registration template) as a Wavefront OBJ mesh, to
    /// look at in any mesh viewer.
    Export {
        /// Shape: a preset name or settings, e.g. "female,weight=0.7".
        #[arg(long, default_value = "default")]
        shape: String,
        /// Motion: a built-in name (arms, squat, twist, step-turn) or a BVH file; rest pose if
        /// absent.
        #[arg(long)]
        motion: Option<String>,
        /// Time in the motion, seconds.
        #[arg(long, default_value_t = 0.0)]
        time: f32,
        /// Export the decimated registration template (vertices taken from the posed body).
        #[arg(long)]
        template: bool,
        /// Output OBJ file.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
    /// Print an asset's contents: sizes, shape targets, parts, template, heights of the presets.
    Info {
        /// Asset file (default: the one embedded in this binary).
        #[arg(long, value_name = "FILE")]
        asset: Option<PathBuf>,
        /// Shape to report on: a preset name or settings, e.g. "male,weight=0.7".
        #[arg(long, default_value = "default")]
        shape: String,
    },
}

/// Runs `deformstream body`.
pub fn run(args: BodyArgs) -> anyhow::Result<()> {
    match args.command {
        BodyCommand::Build {
            makehuman,
            out,
            template_vertices,
        } => build(makehuman, out, template_vertices),
        BodyCommand::Info { asset, shape } => info(asset, &shape),
        BodyCommand::Export {
            shape,
            motion,
            time,
            template,
            out,
        } => export(&shape, motion.as_deref(), time, template, &out),
    }
}

fn build(makehuman: PathBuf, out: PathBuf, template_vertices: usize) -> anyhow::Result<()> {
    anyhow::ensure!(
        makehuman.is_dir(),
        "MakeHuman folder {} not found (pass --makehuman DIR)",
        makehuman.display()
    );
    let opts = BuildOptions {
        template: DecimateOptions {
            target_vertices: template_vertices,
            ..Default::default()
        },
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {pos}/{len}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let asset = build_asset(&makehuman, &opts, &mut |stage| match stage {
        BuildStage::Reading => bar.set_message("reading mesh, rig and weights"),
        BuildStage::Target { done, total } => {
            bar.set_message("reading shape targets");
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        }
        BuildStage::Decimating => {
            bar.set_position(bar.length().unwrap_or(0));
            bar.set_message("decimating the template");
        }
        BuildStage::Finished => bar.finish_and_clear(),
    })
    .with_context(|| format!("building the body asset from {}", makehuman.display()))?;
    let bytes = asset.encode()?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join(ASSET_FILE);
    std::fs::write(&path, &bytes).with_context(|| format!("writing {}", path.display()))?;
    outln!(
        "wrote {} ({:.2} MB): {} vertices, {} triangles, {} shape targets ({} stored), \
         template {} vertices / {} triangles",
        path.display(),
        bytes.len() as f64 / 1e6,
        asset.base.len(),
        asset.triangles.len(),
        asset.info.targets.len(),
        asset.target_offsets.len().saturating_sub(1),
        asset.template_to_full.len(),
        asset.template_triangles.len()
    );
    Ok(())
}

fn info(asset: Option<PathBuf>, shape: &str) -> anyhow::Result<()> {
    let model = match &asset {
        Some(p) => BodyModel::load(p)?,
        None => BodyModel::load_default()?,
    };
    let params = ShapeParams::parse(shape)?;
    let a = model.asset();
    outln!("source:      {}", a.info.source);
    outln!("licence:     {} — {}", a.info.licence, a.info.attribution);
    outln!("frame:       {}", a.info.frame);
    outln!(
        "mesh:        {} vertices, {} triangles; {} bones; {} parts",
        a.base.len(),
        a.triangles.len(),
        a.info.bones.len(),
        a.info.parts.len()
    );
    outln!(
        "targets:     {} named, {} stored, {} entries",
        a.info.targets.len(),
        a.target_offsets.len().saturating_sub(1),
        a.target_indices.len()
    );
    let t = model.template();
    outln!(
        "template:    {} vertices, {} triangles ({})",
        t.len(),
        t.mesh.triangles.len(),
        a.info.template
    );
    let body = model.shape(&params);
    outln!(
        "shape {params}: height {:.3} m, {} floor-contact points",
        body.height(),
        body.skeleton.contacts.len()
    );
    for name in deformstream::body::shape::PRESET_NAMES {
        if let Some(p) = ShapeParams::preset(name) {
            outln!(
                "  preset {name:<9} height {:.3} m",
                model.shape(&p).height()
            );
        }
    }
    outln!("built-in motions: {}", motion::BUILTIN_NAMES.join(", "));
    Ok(())
}

fn export(
    shape: &str,
    motion_name: Option<&str>,
    time: f32,
    template: bool,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    use std::io::Write;
    let model = BodyModel::load_default()?;
    let body = model.shape(&ShapeParams::parse(shape)?);
    let pose = match motion_name {
        None => deformstream::body::Pose::rest(),
        Some(name) => {
            let m = match motion::builtin(name) {
                Some(m) => m,
                None => deformstream::body::bvh::load(std::path::Path::new(name), &body.skeleton)
                    .with_context(|| {
                    format!(
                        "{name} is neither a built-in motion ({}) nor a readable BVH file",
                        motion::BUILTIN_NAMES.join(", ")
                    )
                })?,
            };
            m.sample(time)
                .with_context(|| format!("motion {name} has no frames"))?
        }
    };
    let posed = body.posed(&pose);
    let mesh = if template {
        model.template().mesh_from_full(&posed.vertices)
    } else {
        posed
    };
    let file = std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    writeln!(
        w,
        "# deformstream body export: shape {shape}, motion {motion_name:?} at {time} s"
    )?;
    for v in &mesh.vertices {
        writeln!(w, "v {} {} {}", v.x, v.y, v.z)?;
    }
    for t in &mesh.triangles {
        writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
    }
    w.flush()?;
    outln!(
        "wrote {} ({} vertices, {} triangles)",
        out.display(),
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    Ok(())
}
