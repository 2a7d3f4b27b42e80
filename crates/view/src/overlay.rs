//! Text drawn over the frame: 8×8 bitmap glyphs (the public-domain font8x8 set) on a dimmed
//! backdrop, into a 0x00RRGGBB framebuffer.

use font8x8::{BASIC_FONTS, LATIN_FONTS, UnicodeFonts};

/// Pixels per glyph side at scale 1.
pub const GLYPH: usize = 8;
/// Vertical distance between lines, in glyph units.
const LINE: usize = GLYPH + 2;

/// Draws `lines` from the top-left corner of a `width`×`height` framebuffer at an integer
/// `scale`, on a backdrop darkened to a quarter; characters the font lacks draw as '?'.
pub fn draw_lines(buffer: &mut [u32], width: usize, height: usize, lines: &[String], scale: usize) {
    let scale = scale.max(1);
    let columns = lines.iter().map(|l| l.chars().count()).max().unwrap_or(0);
    let (box_w, box_h) = ((columns * GLYPH + 8) * scale, (lines.len() * LINE + 6) * scale);
    for y in 0..box_h.min(height) {
        for px in &mut buffer[y * width..y * width + box_w.min(width)] {
            *px = (*px >> 2) & 0x003f_3f3f;
        }
    }
    for (row, line) in lines.iter().enumerate() {
        for (column, ch) in line.chars().enumerate() {
            let glyph = BASIC_FONTS
                .get(ch)
                .or_else(|| LATIN_FONTS.get(ch))
                .or_else(|| BASIC_FONTS.get('?'))
                .expect("'?' is in the basic set");
            let (x0, y0) = ((4 + column * GLYPH) * scale, (4 + row * LINE) * scale);
            for (gy, bits) in glyph.iter().enumerate() {
                for gx in 0..GLYPH {
                    if bits & (1 << gx) == 0 {
                        continue;
                    }
                    for sy in 0..scale {
                        for sx in 0..scale {
                            let (x, y) = (x0 + gx * scale + sx, y0 + gy * scale + sy);
                            if x < width && y < height {
                                buffer[y * width + x] = 0x00f0_f0f0;
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_lights_pixels_inside_a_dimmed_box_and_clips_at_the_edges() {
        let (w, h) = (40, 30);
        let mut buffer = vec![0x0080_8080u32; w * h];
        draw_lines(&mut buffer, w, h, &["Hi µ".to_owned(), "a much longer line than fits".to_owned()], 1);
        let lit = buffer.iter().filter(|&&p| p == 0x00f0_f0f0).count();
        assert!(lit > 20, "{lit} glyph pixels");
        assert_eq!(buffer[5 * w + 39] & 0xff, 0x20, "backdrop dimmed to a quarter");
        assert_eq!(buffer[29 * w], 0x0080_8080, "below the box untouched");
        // An empty overlay changes nothing but the backdrop margin.
        let mut clean = vec![0x0080_8080u32; w * h];
        draw_lines(&mut clean, w, h, &[], 2);
        assert_eq!(clean[20 * w + 20], 0x0080_8080);
    }
}
