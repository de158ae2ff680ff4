//! Checks on text that clients give and that is shown to others (dataset names, units).

/// Whether `s` holds a character that is invisible or changes how the text around it is shown: a control
/// character (Unicode general category Cc), a format character (Cf: bidirectional overrides and isolates,
/// zero-width spaces and joiners, the byte-order mark, soft hyphens, invisible operators, tags) or a line or
/// paragraph separator (Zl, Zp).
pub fn has_hidden_characters(s: &str) -> bool {
    s.chars().any(is_hidden)
}

/// See [`has_hidden_characters`].
pub fn is_hidden(c: char) -> bool {
    c.is_control() || is_format(c) || matches!(c, '\u{2028}' | '\u{2029}')
}

/// Unicode general category Cf (Unicode 16.0).
fn is_format(c: char) -> bool {
    const CF: &[(u32, u32)] = &[
        (0x00AD, 0x00AD),
        (0x0600, 0x0605),
        (0x061C, 0x061C),
        (0x06DD, 0x06DD),
        (0x070F, 0x070F),
        (0x0890, 0x0891),
        (0x08E2, 0x08E2),
        (0x180E, 0x180E),
        (0x200B, 0x200F),
        (0x202A, 0x202E),
        (0x2060, 0x2064),
        (0x2066, 0x206F),
        (0xFEFF, 0xFEFF),
        (0xFFF9, 0xFFFB),
        (0x110BD, 0x110BD),
        (0x110CD, 0x110CD),
        (0x13430, 0x1343F),
        (0x1BCA0, 0x1BCA3),
        (0x1D173, 0x1D17A),
        (0xE0001, 0xE0001),
        (0xE0020, 0xE007F),
    ];
    let c = u32::from(c);
    CF.iter().any(|&(lo, hi)| (lo..=hi).contains(&c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hidden_characters_are_found() {
        for c in [
            '\u{0}',
            '\n',
            '\u{7f}',
            '\u{85}',
            '\u{ad}',
            '\u{200b}',
            '\u{200d}',
            '\u{200e}',
            '\u{202e}',
            '\u{2066}',
            '\u{2069}',
            '\u{2028}',
            '\u{feff}',
            '\u{e0041}',
        ] {
            assert!(has_hidden_characters(&format!("a{c}b")), "U+{:04X}", u32::from(c));
        }
        for s in [
            "head CT",
            "Kopf (T1) ü",
            "頭部",
            "שלום",
            "مرحبا",
            "x²+y²",
            "😀",
            "a-b_c.d",
        ] {
            assert!(!has_hidden_characters(s), "{s}");
        }
    }
}
