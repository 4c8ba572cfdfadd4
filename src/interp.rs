//! The push/pull `Interpolator` API (foundation issue).
