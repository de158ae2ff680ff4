//! Every window of consecutive elements composed by an associative operation, in O(n) per window length instead of
//! O(n x span): the pre-integration tables' segments are such windows of equal sub-layers (RGBA `over`, KM stacks).

/// Every window of `span` consecutive elements of `seq`, composed front to back by the associative `then`: element
/// `i` is `seq[i] then ... then seq[i + span - 1]`. Blocks of `span`: a window is the suffix of its block composed
/// with the prefix of the next.
pub(crate) fn windows<T: Copy>(seq: &[T], span: usize, then: impl Fn(T, T) -> T) -> Vec<T> {
    let n = seq.len();
    if span == 0 || span > n {
        return Vec::new();
    }
    let mut suffix = seq.to_vec();
    let mut prefix = seq.to_vec();
    for start in (0..n).step_by(span) {
        let end = (start + span).min(n);
        for i in (start..end - 1).rev() {
            suffix[i] = then(seq[i], suffix[i + 1]);
        }
        for i in start + 1..end {
            prefix[i] = then(prefix[i - 1], seq[i]);
        }
    }
    (0..=n - span)
        .map(|i| {
            if i % span == 0 {
                suffix[i]
            } else {
                then(suffix[i], prefix[i + span - 1])
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// String concatenation is associative and shows the order: every window is its elements in order.
    #[test]
    fn windows_are_their_elements_composed_in_order() {
        let seq: Vec<&'static str> = vec!["a", "b", "c", "d", "e", "f", "g"];
        let cat = |a: &'static str, b: &'static str| -> &'static str { Box::leak(format!("{a}{b}").into_boxed_str()) };
        for span in 1..=seq.len() {
            let w = windows(&seq, span, cat);
            assert_eq!(w.len(), seq.len() + 1 - span);
            for (i, got) in w.iter().enumerate() {
                assert_eq!(*got, seq[i..i + span].concat(), "span {span} at {i}");
            }
        }
        assert!(windows(&seq, 0, cat).is_empty());
        assert!(windows(&seq, 8, cat).is_empty());
    }
}
