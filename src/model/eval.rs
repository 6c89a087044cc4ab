//! Held-out evaluation of a model (filled in below).
