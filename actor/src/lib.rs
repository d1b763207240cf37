//! Actor (filled by the actors issue).
