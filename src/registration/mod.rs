//! Registration (placeholder).
