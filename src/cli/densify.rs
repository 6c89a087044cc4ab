//! `deformstream densify` (being built).

/// Arguments of `deformstream densify`.
#[derive(clap::Args, Debug)]
pub struct DensifyArgs {}

/// Runs `deformstream densify`.
pub fn run(_args: DensifyArgs) -> anyhow::Result<()> {
    anyhow::bail!("`densify` is being built")
}
