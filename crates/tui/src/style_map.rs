//! A text picture of a buffer's colours, for snapshot tests: one letter
//! per distinct (fg, bg, modifier) triple, in order of first appearance,
//! followed by the legend. A colour regression changes the letters or the
//! legend even when the glyphs stay the same.

use ratatui::buffer::Buffer;
use std::fmt::Write;

/// Letters used for styles, in order; styles past the end share '?'.
const LETTERS: &str = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789";

/// The glyphs of the buffer, one line per row.
pub fn buffer_text(buf: &Buffer) -> String {
    let a = buf.area;
    let mut s = String::new();
    for y in a.y..a.y + a.height {
        for x in a.x..a.x + a.width {
            s.push_str(buf[(x, y)].symbol());
        }
        s.push('\n');
    }
    s
}

/// The style map and its legend.
pub fn buffer_style_map(buf: &Buffer) -> String {
    let a = buf.area;
    let mut styles: Vec<String> = Vec::new();
    let letters: Vec<char> = LETTERS.chars().collect();
    let mut map = String::new();
    for y in a.y..a.y + a.height {
        for x in a.x..a.x + a.width {
            let c = &buf[(x, y)];
            let key = format!("fg={:?} bg={:?} mod={:?}", c.fg, c.bg, c.modifier);
            let i = match styles.iter().position(|k| *k == key) {
                Some(i) => i,
                None => {
                    styles.push(key);
                    styles.len() - 1
                }
            };
            map.push(letters.get(i).copied().unwrap_or('?'));
        }
        map.push('\n');
    }
    map.push_str("legend:\n");
    for (i, k) in styles.iter().enumerate() {
        let _ = writeln!(map, "  {} {}", letters.get(i).copied().unwrap_or('?'), k);
    }
    map
}
