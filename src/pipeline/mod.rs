//! pipeline stage (DESIGN §1).
