//! Several people at once: a track per person, with an identity that lasts.
//!
//! The preprocessor cuts a frame into one scan per person
//! ([`crate::preprocess::Preprocessor::process_people_into`]); [`identity`] decides which
//! track each scan belongs to; [`tracker`] registers every tracked person with a registrar
//! of their own, side by side on the thread pool. One person is the case of a single track.

pub mod identity;
pub mod tracker;

pub use identity::{Assignment, Detection, Identities, IdentityConfig, IdentityEvent};
pub use tracker::{flatness_m, PeopleConfig, PeopleFrame, PeopleTracker, PersonResult, FLAT_M};
