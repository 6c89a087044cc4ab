//! preprocess stage (DESIGN §1).
