//! `deformstream body` (being built).

/// Arguments of `deformstream body`.
#[derive(clap::Args, Debug)]
pub struct BodyArgs {}

/// Runs `deformstream body`.
pub fn run(_args: BodyArgs) -> anyhow::Result<()> {
    anyhow::bail!("`body` is being built")
}
