//! Derivatives (to come).
