//! viz stage (DESIGN §1).
