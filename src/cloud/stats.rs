//! Order statistics over per-point values (distances, spacings, depths),
//! shared by the stages that need a robust typical value of a cloud.

/// The median (the upper one for even counts); reorders `values` in linear
/// time. `None` when empty. NaN sorts last, as [`f64::total_cmp`] orders it.
pub fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let middle = values.len() / 2;
    Some(*values.select_nth_unstable_by(middle, f64::total_cmp).1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_of_an_odd_count_is_the_middle_value_whatever_the_order() {
        assert_eq!(median(&mut [5.0, -1.0, 3.0, 9.0, 0.5]), Some(3.0));
    }

    #[test]
    fn the_median_of_an_even_count_is_the_upper_middle_value() {
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(3.0));
    }

    #[test]
    fn nothing_has_no_median() {
        assert_eq!(median(&mut []), None);
    }
}
