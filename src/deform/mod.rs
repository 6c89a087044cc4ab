//! The mesh-free MLS deformation basis (DESIGN §3, paper §3–4 and supplement).
