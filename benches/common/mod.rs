//! What the Rust benches share.

/// The `k`-th command-line argument as a number, or `default`.
pub fn arg(k: usize, default: usize) -> usize {
    std::env::args()
        .nth(k)
        .and_then(|a| a.parse().ok())
        .unwrap_or(default)
}
