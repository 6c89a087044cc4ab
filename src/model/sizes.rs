//! Network sizes (stored in the sidecar, so a model file always says what it is).

use super::fourier;
use serde::{Deserialize, Serialize};

/// Sizes of the auto-encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelSizes {
    /// Fourier frequencies per axis (features = 6 × this).
    pub fourier_frequencies: usize,
    /// Shortest Fourier period, metres.
    pub fourier_min_period_m: f32,
    /// Widths of the point-wise encoder layers.
    pub encoder_widths: Vec<usize>,
    /// Latent dimension D.
    pub latent: usize,
    /// Widths of the decoder's hidden layers.
    pub decoder_widths: Vec<usize>,
    /// Nodes K (decoder output 3K).
    pub nodes: usize,
    /// Metres per unit of the decoder's last layer.
    pub output_scale: f32,
    /// Points the encoder sees (clouds are subsampled to this many).
    pub encoder_points: usize,
}

impl ModelSizes {
    /// The sizes of the shipped model (chosen by measurement: docs/experiments/latent-prior.md).
    pub fn default_for(nodes: usize) -> Self {
        Self {
            fourier_frequencies: 8,
            fourier_min_period_m: 0.08,
            encoder_widths: vec![64, 128, 128],
            latent: 64,
            decoder_widths: vec![256, 512],
            nodes,
            output_scale: 0.5,
            encoder_points: 512,
        }
    }

    /// Width of the Fourier encoding.
    pub fn feature_width(&self) -> usize {
        fourier::width(self.fourier_frequencies)
    }

    /// The Fourier frequencies.
    pub fn frequencies(&self) -> Vec<f32> {
        fourier::frequencies(self.fourier_frequencies, self.fourier_min_period_m)
    }

    /// Checks the sizes are usable.
    pub fn validate(&self) -> Result<(), String> {
        if self.fourier_frequencies == 0
            || self.latent == 0
            || self.nodes == 0
            || self.encoder_widths.is_empty()
            || self.encoder_points == 0
            || self.encoder_widths.contains(&0)
            || self.decoder_widths.contains(&0)
        {
            return Err(format!("unusable model sizes {self:?}"));
        }
        if !(self.fourier_min_period_m > 0.0 && self.output_scale > 0.0) {
            return Err("Fourier period and output scale must be positive".into());
        }
        Ok(())
    }
}
