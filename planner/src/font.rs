//! A built-in single-stroke font for board writing: A-Z, 0-9 and basic punctuation, each
//! glyph a few polylines on a 4 x 6 grid (x right, y up). Lower-case letters are written
//! as capitals.

/// Strokes of one glyph: points as "xy" digit pairs, strokes separated by '|'.
fn glyph_source(c: char) -> Option<&'static str> {
    Some(match c.to_ascii_uppercase() {
        'A' => "00 26 40|13 33",
        'B' => "00 06 36 45 44 33 03|33 42 41 30 00",
        'C' => "45 36 16 05 01 10 30 41",
        'D' => "00 06 26 45 41 20 00",
        'E' => "46 06 00 40|03 33",
        'F' => "46 06 00|03 33",
        'G' => "45 36 16 05 01 10 30 41 43 23",
        'H' => "00 06|40 46|03 43",
        'I' => "06 46|26 20|00 40",
        'J' => "46 41 30 10 01",
        'K' => "00 06|46 02|13 40",
        'L' => "06 00 40",
        'M' => "00 06 23 46 40",
        'N' => "00 06 40 46",
        'O' => "16 36 45 41 30 10 01 05 16",
        'P' => "00 06 36 45 44 33 03",
        'Q' => "16 36 45 41 30 10 01 05 16|22 40",
        'R' => "00 06 36 45 44 33 03|23 40",
        'S' => "45 36 16 05 04 13 33 42 41 30 10 01",
        'T' => "06 46|26 20",
        'U' => "06 01 10 30 41 46",
        'V' => "06 20 46",
        'W' => "06 10 23 30 46",
        'X' => "06 40|00 46",
        'Y' => "06 23 46|23 20",
        'Z' => "06 46 00 40",
        '0' => "16 36 45 41 30 10 01 05 16|05 41",
        '1' => "15 26 20|00 40",
        '2' => "05 16 36 45 44 00 40",
        '3' => "05 16 36 45 44 33 13|33 42 41 30 10 01",
        '4' => "30 36 02 42",
        '5' => "46 06 04 34 43 41 30 10 01",
        '6' => "45 36 16 05 01 10 30 41 42 33 03",
        '7' => "06 46 10",
        '8' => "13 04 05 16 36 45 44 33 13 02 01 10 30 41 42 33",
        '9' => "43 13 04 05 16 36 45 41 30 10 01",
        '.' => "10 11 21 20 10",
        ',' => "21 20 11",
        '-' => "03 43",
        '+' => "03 43|25 21",
        '=' => "02 42|04 44",
        '!' => "26 22|21 20",
        '?' => "05 16 36 45 44 33 23 22|21 20",
        ':' => "24 25|21 20",
        '/' => "00 46",
        '\'' => "26 24",
        ' ' => "",
        _ => return None,
    })
}

/// Grid units from one glyph's origin to the next.
pub const ADVANCE: f64 = 6.0;
/// Glyph height in grid units.
pub const HEIGHT: f64 = 6.0;

/// Strokes of `c` in grid units, or None when the font has no such glyph.
pub fn glyph(c: char) -> Option<Vec<Vec<(f64, f64)>>> {
    let source = glyph_source(c)?;
    Some(
        source
            .split('|')
            .filter(|s| !s.trim().is_empty())
            .map(|stroke| {
                stroke
                    .split_whitespace()
                    .map(|p| {
                        let b = p.as_bytes();
                        (f64::from(b[0] - b'0'), f64::from(b[1] - b'0'))
                    })
                    .collect()
            })
            .collect(),
    )
}

/// A character of `board.text` the stroke font lacks.
#[derive(Debug, thiserror::Error)]
#[error("board.text: character {character:?} at position {position} is not in the stroke font")]
pub struct NotInFont {
    pub character: char,
    pub position: usize,
}

/// Strokes of a whole text in grid units, glyphs placed left to right; the first
/// character the font lacks is an error naming it.
pub fn text_strokes(text: &str) -> Result<Vec<Vec<(f64, f64)>>, NotInFont> {
    let mut strokes = Vec::new();
    for (i, c) in text.chars().enumerate() {
        let g = glyph(c).ok_or(NotInFont { character: c, position: i })?;
        let dx = i as f64 * ADVANCE;
        strokes.extend(g.into_iter().map(|s| s.into_iter().map(|(x, y)| (x + dx, y)).collect::<Vec<_>>()));
    }
    Ok(strokes)
}

/// Width of a text in grid units.
pub fn text_width(text: &str) -> f64 {
    (text.chars().count() as f64 * ADVANCE - (ADVANCE - 4.0)).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_promised_character_has_strokes_on_the_grid() {
        for c in ('A'..='Z').chain('0'..='9').chain(".,-+=!?:/'".chars()) {
            let g = glyph(c).unwrap_or_else(|| panic!("{c} missing"));
            assert!(!g.is_empty(), "{c}");
            for stroke in &g {
                assert!(stroke.len() >= 2, "{c}: a stroke needs two points");
                assert!(stroke.iter().all(|&(x, y)| (0.0..=4.0).contains(&x) && (0.0..=6.0).contains(&y)), "{c}");
            }
        }
        assert_eq!(glyph('z'), glyph('Z'));
        assert!(glyph(' ').unwrap().is_empty());
    }

    #[test]
    fn unknown_character_is_named() {
        let e = text_strokes("ZJ#U").unwrap_err();
        assert!(e.to_string().contains("'#' at position 2"), "{e}");
    }

    #[test]
    fn zju_has_the_expected_strokes() {
        let s = text_strokes("ZJU").unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s[0][0], (0.0, 6.0));
        assert_eq!(s[2][0], (12.0, 6.0));
        assert_eq!(text_width("ZJU"), 16.0);
    }
}
