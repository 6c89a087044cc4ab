//! `deformstream synth` (being built).

/// Arguments of `deformstream synth`.
#[derive(clap::Args, Debug)]
pub struct SynthArgs {}

/// Runs `deformstream synth`.
pub fn run(_args: SynthArgs) -> anyhow::Result<()> {
    anyhow::bail!("`synth` is being built")
}
