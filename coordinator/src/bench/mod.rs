//! Benchmarks: commands that print measured figures (never timed tests).

pub mod accuracy;
pub mod coordinator;
pub mod dice;
pub mod mesh;
pub mod optimizer;
pub mod sim;
pub mod stability;
pub mod validate;

/// The median of `values` (sorted in place), the mean of the middle two for an even count;
/// `None` when there are none.
pub fn median(values: &mut [f64]) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(values[n / 2]),
        _ => Some(0.5 * (values[n / 2 - 1] + values[n / 2])),
    }
}

/// Each distinct item once, in the order of its first appearance.
pub fn distinct<T: PartialEq>(items: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for item in items {
        if !out.contains(&item) {
            out.push(item);
        }
    }
    out
}
