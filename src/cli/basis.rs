//! `deformstream basis` (being built).

/// Arguments of `deformstream basis`.
#[derive(clap::Args, Debug)]
pub struct BasisArgs {}

/// Runs `deformstream basis`.
pub fn run(_args: BasisArgs) -> anyhow::Result<()> {
    anyhow::bail!("`basis` is being built")
}
