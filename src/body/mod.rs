//! The MakeHuman body: asset, shaping, skinning, motion (DESIGN §8).
