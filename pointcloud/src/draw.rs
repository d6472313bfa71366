//! Drawing for pictures a person reads (overlays, report sheets): blended pixels, lines, rectangles, dots, pasted
//! images scaled to fit, and text in an 8×8 bitmap font.

use font8x8::{BASIC_FONTS, UnicodeFonts};

use crate::color::ColorImage;
use crate::error::Result;

/// An RGB picture being drawn on; coordinates outside it are clipped.
#[derive(Debug, Clone)]
pub struct Canvas {
    width: i64,
    height: i64,
    pixels: Vec<[u8; 3]>,
}

impl Canvas {
    /// A canvas filled with `background`.
    pub fn new(width: u32, height: u32, background: [u8; 3]) -> Self {
        Self {
            width: i64::from(width),
            height: i64::from(height),
            pixels: vec![background; width as usize * height as usize],
        }
    }

    /// A canvas holding a copy of `image`.
    pub fn from_image(image: &ColorImage) -> Self {
        Self {
            width: i64::from(image.width()),
            height: i64::from(image.height()),
            pixels: image.as_slice().to_vec(),
        }
    }

    /// The picture drawn.
    ///
    /// # Errors
    /// Never for a canvas made here (the size always matches).
    pub fn into_image(self) -> Result<ColorImage> {
        ColorImage::from_pixels(self.width as u32, self.height as u32, self.pixels)
    }

    /// Blends colour `c` over pixel (u, v) with opacity `alpha` in [0, 1].
    pub fn blend(&mut self, u: i64, v: i64, c: [u8; 3], alpha: f32) {
        if u >= 0 && v >= 0 && u < self.width && v < self.height {
            let p = &mut self.pixels[(v * self.width + u) as usize];
            for k in 0..3 {
                p[k] = (f32::from(p[k]) * (1.0 - alpha) + f32::from(c[k]) * alpha).round() as u8;
            }
        }
    }

    /// The outline of the rectangle with corners (x0, y0) and (x1, y1), `thickness` pixels inward.
    pub fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3], thickness: i64) {
        for t in 0..thickness {
            for u in x0..=x1 {
                self.blend(u, y0 + t, c, 1.0);
                self.blend(u, y1 - t, c, 1.0);
            }
            for v in y0..=y1 {
                self.blend(x0 + t, v, c, 1.0);
                self.blend(x1 - t, v, c, 1.0);
            }
        }
    }

    /// A filled rectangle.
    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for v in y0..=y1 {
            for u in x0..=x1 {
                self.blend(u, v, c, 1.0);
            }
        }
    }

    /// A square dot of side `2·radius + 1` centred on (u, v).
    pub fn dot(&mut self, u: f64, v: f64, radius: i64, c: [u8; 3]) {
        let (u, v) = (u.round() as i64, v.round() as i64);
        self.fill_rect(u - radius, v - radius, u + radius, v + radius, c);
    }

    /// A line from (x0, y0) to (x1, y1), `thickness` pixels wide.
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3], thickness: i64) {
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).clamp(1, 1 << 16);
        let r = (thickness - 1) / 2;
        for k in 0..=steps {
            let t = k as f64 / steps as f64;
            let (u, v) = ((x0 + (x1 - x0) * t).round() as i64, (y0 + (y1 - y0) * t).round() as i64);
            for dv in -r..=r {
                for du in -r..=r {
                    self.blend(u + du, v + dv, c, 1.0);
                }
            }
        }
    }

    /// Pastes `image` scaled (nearest pixel) to fit a `w × h` box at (x, y), keeping its aspect ratio; returns
    /// the scale and the offset of its top-left corner, to draw over it in the image's coordinates.
    pub fn paste_fit(&mut self, image: &ColorImage, x: i64, y: i64, w: i64, h: i64) -> (f64, i64, i64) {
        let (iw, ih) = (f64::from(image.width()), f64::from(image.height()));
        if iw <= 0.0 || ih <= 0.0 {
            return (1.0, x, y);
        }
        let s = (w as f64 / iw).min(h as f64 / ih);
        let (pw, ph) = ((iw * s).floor() as i64, (ih * s).floor() as i64);
        let (ox, oy) = (x + (w - pw) / 2, y + (h - ph) / 2);
        for v in 0..ph {
            for u in 0..pw {
                let (su, sv) = (((u as f64 + 0.5) / s) as u32, ((v as f64 + 0.5) / s) as u32);
                let c = image.get(su.min(image.width() - 1), sv.min(image.height() - 1));
                self.blend(ox + u, oy + v, c, 1.0);
            }
        }
        (s, ox, oy)
    }

    /// Text in an 8×8 font, `scale` pixels per font pixel, on a band of `bg` (opacity 0.85), top-left at (x, y).
    pub fn text_scaled(&mut self, x: i64, y: i64, s: &str, fg: [u8; 3], bg: Option<[u8; 3]>, scale: i64) {
        let scale = scale.max(1);
        let width = 8 * scale * s.chars().count() as i64;
        if let Some(bg) = bg {
            for v in y - 1..y + 8 * scale + 1 {
                for u in x - 1..x + width + 1 {
                    self.blend(u, v, bg, 0.85);
                }
            }
        }
        for (i, ch) in s.chars().enumerate() {
            let glyph = BASIC_FONTS.get(ch).or_else(|| BASIC_FONTS.get('?')).unwrap_or([0; 8]);
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        let (u, v) = (x + scale * (8 * i as i64 + col), y + scale * row as i64);
                        self.fill_rect(u, v, u + scale - 1, v + scale - 1, fg);
                    }
                }
            }
        }
    }

    /// Text in an 8×8 font on a band of `bg`, top-left at (x, y).
    pub fn text(&mut self, x: i64, y: i64, s: &str, fg: [u8; 3], bg: [u8; 3]) {
        self.text_scaled(x, y, s, fg, Some(bg), 1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_land_where_drawn_and_clip_at_the_edges() {
        let mut c = Canvas::new(40, 30, [0, 0, 0]);
        c.line(0.0, 0.0, 39.0, 29.0, [255, 0, 0], 1);
        c.rect(-5, -5, 100, 100, [0, 255, 0], 1);
        c.dot(20.0, 15.0, 1, [0, 0, 255]);
        c.text(2, 20, "A", [255, 255, 255], [9, 9, 9]);
        let img = c.into_image().unwrap();
        assert_eq!(img.get(20, 15), [0, 0, 255]);
        assert_eq!(img.get(39, 29), [255, 0, 0]);
        assert_eq!(img.get(0, 29), [0, 0, 0], "the rectangle lies outside");
        let white = (20..28)
            .flat_map(|v| (2..10).map(move |u| (u, v)))
            .filter(|&(u, v)| img.get(u, v) == [255; 3])
            .count();
        assert!(white > 5, "{white}");
        let src = ColorImage::from_pixels(4, 2, vec![[200, 10, 10]; 8]).unwrap();
        let mut c = Canvas::new(40, 30, [0, 0, 0]);
        let (s, ox, oy) = c.paste_fit(&src, 0, 0, 40, 30);
        assert_eq!((s, ox, oy), (10.0, 0, 5));
        let img = c.into_image().unwrap();
        assert_eq!(img.get(39, 24), [200, 10, 10]);
        assert_eq!(img.get(39, 25), [0, 0, 0]);
    }
}
