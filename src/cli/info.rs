//! `deformstream info` (being built).

/// Arguments of `deformstream info`.
#[derive(clap::Args, Debug)]
pub struct InfoArgs {}

/// Runs `deformstream info`.
pub fn run(_args: InfoArgs) -> anyhow::Result<()> {
    anyhow::bail!("`info` is being built")
}
