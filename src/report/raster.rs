//! The figures' PNGs: a plotters drawing backend that draws a figure laid out in
//! [`PNG_SCALE`]-times smaller "CSS" pixels onto a bitmap of [`PNG_SCALE`] times as many
//! pixels each way (a high-density PNG, shown on the page at the figure's layout
//! size), with its own text rasteriser.
//!
//! Why its own text: plotters 0.3's ab_glyph font backend puts each glyph's bitmap at
//! the pen position truncated to a whole pixel and leaves out the glyph's left side
//! bearing (`px_bounds().min.x`, measured from the pen). Narrow glyphs with wide
//! bearings ('1', 'i', 'l', 'm') are therefore drawn up to two pixels left of where
//! the font puts them while the pen still advances by the true width, which at 11–15 px
//! opens visible gaps ("tim e", "1 0"). Here every glyph is laid out at its fractional
//! pen position with the font's kerning, and its outline rasterised where the font
//! places it. The layout box (width: the sum of advances and kerning; height: plotters'
//! `size / 1.24`) and the baseline (half the size below the box's top) are plotters'
//! own, so charts are laid out exactly as before and as in the SVG.
//!
//! Lines of width w are drawn as 2w (at a scale of 2) adjacent one-pixel lines across
//! the line's minor axis: joins stay closed and no miter spikes out, which plotters'
//! polygonised wide lines do at the sharp reversals of a chattering signal.

use ab_glyph::{point, Font, FontRef, ScaleFont};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use plotters_backend::{BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind};
use std::sync::OnceLock;

/// DejaVu Sans (see FONT-LICENSE.txt), the one font of every figure, PNG and SVG.
pub(crate) static FONT: &[u8] = include_bytes!("DejaVuSans.ttf");
/// The family name plotters knows [`FONT`] by.
pub(crate) const FONT_FAMILY: &str = "sans-serif";

/// Registers the embedded font once.
pub(crate) fn ensure_font() -> Result<(), super::ReportError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT_FAMILY, plotters::style::FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(super::ReportError::Plot {
            figure: "(font)".into(),
            message: "the embedded DejaVu Sans font cannot be read".into(),
        })
    }
}

/// Bitmap pixels per layout pixel, each way.
pub(crate) const PNG_SCALE: u32 = 2;
const S: i32 = PNG_SCALE as i32;

/// The embedded DejaVu Sans, parsed once.
fn font() -> &'static FontRef<'static> {
    static PARSED: OnceLock<FontRef<'static>> = OnceLock::new();
    PARSED.get_or_init(|| FontRef::try_from_slice(FONT).expect("the embedded DejaVu Sans is a valid font"))
}

/// `(x, y, coverage)` of every pixel of `text` set at `px` pixels, in a frame whose
/// origin is the pen's start at the top of plotters' layout box (the baseline at
/// `y = px / 2`), and the text's advance width in pixels.
pub(crate) fn rasterise(text: &str, px: f32) -> (Vec<(i32, i32, f32)>, f32) {
    let f = font().as_scaled(px);
    let baseline = px / 2.0;
    let mut pen = 0.0f32;
    let mut prev = None;
    let mut out = Vec::new();
    for c in text.chars() {
        let id = f.glyph_id(c);
        if let Some(p) = prev {
            pen += f.kern(p, id);
        }
        prev = Some(id);
        let glyph = id.with_scale_and_position(px, point(pen, baseline));
        if let Some(q) = f.outline_glyph(glyph) {
            let b = q.px_bounds();
            let (x0, y0) = (b.min.x as i32, b.min.y as i32);
            q.draw(|x, y, cov| {
                if cov > 0.0 {
                    out.push((x0 + x as i32, y0 + y as i32, cov.min(1.0)));
                }
            });
        }
        pen += f.h_advance(id);
    }
    (out, pen)
}

/// A style of the inner bitmap: the colour of `BackendStyle` with its width scaled.
struct Wide {
    color: BackendColor,
    width: u32,
}

impl BackendStyle for Wide {
    fn color(&self) -> BackendColor {
        self.color
    }
    fn stroke_width(&self) -> u32 {
        self.width
    }
}

/// Draws in layout pixels onto `inner`, a bitmap [`PNG_SCALE`] times larger.
pub(crate) struct HiDpi<'a> {
    inner: BitMapBackend<'a>,
    size: (u32, u32),
}

type Res<'a> = Result<(), DrawingErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>>;

impl<'a> HiDpi<'a> {
    /// A PNG at `path` for a figure laid out at `size` (layout pixels).
    pub(crate) fn new(path: &'a std::path::Path, size: (u32, u32)) -> Self {
        HiDpi {
            inner: BitMapBackend::new(path, (size.0 * PNG_SCALE, size.1 * PNG_SCALE)),
            size,
        }
    }

    /// The same onto an RGB buffer of `size · PNG_SCALE` pixels.
    #[cfg(test)]
    pub(crate) fn with_buffer(buf: &'a mut [u8], size: (u32, u32)) -> Self {
        HiDpi {
            inner: BitMapBackend::with_buffer(buf, (size.0 * PNG_SCALE, size.1 * PNG_SCALE)),
            size,
        }
    }

    /// A line of `width` layout pixels from `a` to `b` (layout pixels). Layout pixel p
    /// is the bitmap's block `S p ..= S p + S − 1`; the line is `S · width` one-pixel
    /// lines side by side across its minor axis, centred on the blocks' centres.
    fn thick(&mut self, a: BackendCoord, b: BackendCoord, color: BackendColor, width: u32) -> Res<'a> {
        if color.alpha == 0.0 || width == 0 {
            return Ok(());
        }
        let n = width as i32 * S;
        // the first pixel's offset from a block's first row (or column)
        let first = S / 2 - n / 2;
        if a.1 == b.1 || a.0 == b.0 {
            // horizontal or vertical: a filled rectangle over the whole blocks (the
            // bitmap fills up to, not including, its lower right corner)
            let (x0, x1) = (a.0.min(b.0) * S, a.0.max(b.0) * S + S);
            let (y0, y1) = (a.1.min(b.1) * S, a.1.max(b.1) * S + S);
            let (ul, br) = if a.1 == b.1 {
                ((x0, a.1 * S + first), (x1, a.1 * S + first + n))
            } else {
                ((a.0 * S + first, y0), (a.0 * S + first + n, y1))
            };
            return self.inner.draw_rect(ul, br, &color, true);
        }
        let c = |p: BackendCoord| (p.0 * S + S / 2, p.1 * S + S / 2);
        let (p, q) = (c(a), c(b));
        let mostly_horizontal = (b.0 - a.0).abs() >= (b.1 - a.1).abs();
        let one = Wide { color, width: 1 };
        for k in 0..n {
            let o = first + k - S / 2;
            let (p, q) = if mostly_horizontal {
                ((p.0, p.1 + o), (q.0, q.1 + o))
            } else {
                ((p.0 + o, p.1), (q.0 + o, q.1))
            };
            self.inner.draw_line(p, q, &one)?;
        }
        Ok(())
    }
}

impl<'a> DrawingBackend for HiDpi<'a> {
    type ErrorType = <BitMapBackend<'a> as DrawingBackend>::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.size
    }
    fn ensure_prepared(&mut self) -> Res<'a> {
        self.inner.ensure_prepared()
    }
    fn present(&mut self) -> Res<'a> {
        self.inner.present()
    }
    fn draw_pixel(&mut self, p: BackendCoord, color: BackendColor) -> Res<'a> {
        self.inner
            .draw_rect((p.0 * S, p.1 * S), (p.0 * S + S, p.1 * S + S), &color, true)
    }
    fn draw_line<St: BackendStyle>(&mut self, from: BackendCoord, to: BackendCoord, style: &St) -> Res<'a> {
        self.thick(from, to, style.color(), style.stroke_width())
    }
    fn draw_rect<St: BackendStyle>(
        &mut self,
        ul: BackendCoord,
        br: BackendCoord,
        style: &St,
        fill: bool,
    ) -> Res<'a> {
        if fill {
            // as the bitmap fills: up to, not including, the lower right corner
            let color = style.color();
            self.inner
                .draw_rect((ul.0 * S, ul.1 * S), (br.0 * S, br.1 * S), &color, true)
        } else {
            let (c, w) = (style.color(), style.stroke_width());
            self.thick(ul, (br.0, ul.1), c, w)?;
            self.thick((br.0, ul.1), br, c, w)?;
            self.thick(br, (ul.0, br.1), c, w)?;
            self.thick((ul.0, br.1), ul, c, w)
        }
    }
    fn draw_path<St: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &St,
    ) -> Res<'a> {
        let (c, w) = (style.color(), style.stroke_width());
        let mut prev: Option<BackendCoord> = None;
        for p in path {
            if let Some(q) = prev {
                self.thick(q, p, c, w)?;
            }
            prev = Some(p);
        }
        Ok(())
    }
    fn draw_circle<St: BackendStyle>(
        &mut self,
        centre: BackendCoord,
        radius: u32,
        style: &St,
        fill: bool,
    ) -> Res<'a> {
        let wide = Wide {
            color: style.color(),
            width: style.stroke_width() * PNG_SCALE,
        };
        self.inner.draw_circle(
            (centre.0 * S + S / 2, centre.1 * S + S / 2),
            radius * PNG_SCALE,
            &wide,
            fill,
        )
    }
    fn fill_polygon<St: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &St,
    ) -> Res<'a> {
        let color = style.color();
        let v: Vec<BackendCoord> = vert
            .into_iter()
            .map(|p| (p.0 * S + S / 2, p.1 * S + S / 2))
            .collect();
        self.inner.fill_polygon(v, &color)
    }
    fn draw_text<T: BackendTextStyle>(&mut self, text: &str, style: &T, pos: BackendCoord) -> Res<'a> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let size = style.size();
        // plotters' layout box, in layout pixels
        let (pixels, advance) = rasterise(text, (size * f64::from(PNG_SCALE)) as f32);
        let width = (advance / PNG_SCALE as f32) as i32;
        let height = (size / 1.24) as i32;
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -width,
            HPos::Center => -width / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -height / 2,
            VPos::Bottom => -height,
        };
        let trans = style.transform();
        let (w, h) = (self.size.0 as i32 * S, self.size.1 as i32 * S);
        for (x, y, cov) in pixels {
            let (x, y) = trans.transform(x + dx * S, y + dy * S);
            let (x, y) = (pos.0 * S + x, pos.1 * S + y);
            if x >= 0 && x < w && y >= 0 && y < h {
                self.inner.draw_pixel((x, y), color.mix(f64::from(cov)))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The runs of inked columns of `pixels`: `(first, last)` column of each.
    fn ink_runs(pixels: &[(i32, i32, f32)]) -> Vec<(i32, i32)> {
        let mut cols: Vec<i32> = pixels.iter().filter(|p| p.2 > 0.25).map(|p| p.0).collect();
        cols.sort_unstable();
        cols.dedup();
        let mut runs: Vec<(i32, i32)> = Vec::new();
        for c in cols {
            match runs.last_mut() {
                Some(r) if c == r.1 + 1 => r.1 = c,
                _ => runs.push((c, c)),
            }
        }
        runs
    }

    /// Each glyph's ink starts where the font's metrics put it: the pen (the sum of
    /// the advances and kerning before it) plus its left side bearing, to within the
    /// pixel that rasterising at a fractional position can move it. plotters' own
    /// backend drops the bearing, so each glyph would start its bearing (one to three
    /// pixels at this size, different per glyph) early.
    #[test]
    fn glyphs_sit_where_the_font_puts_them() {
        let px = 28.0;
        let f = font().as_scaled(px);
        for text in ["10", "1010", "time", "l1i"] {
            let (pixels, _) = rasterise(text, px);
            let runs = ink_runs(&pixels);
            let chars: Vec<char> = text.chars().collect();
            assert_eq!(runs.len(), chars.len(), "{text}: {runs:?}");
            let mut pen = 0.0f32;
            for (i, c) in chars.iter().enumerate() {
                let id = f.glyph_id(*c);
                if i > 0 {
                    pen += f.kern(f.glyph_id(chars[i - 1]), id);
                }
                let want = pen + f.h_side_bearing(id);
                let got = runs[i].0 as f32;
                assert!(
                    (got - want).abs() <= 1.0,
                    "{text}: '{c}' inked from {got}, the font puts it at {want}"
                );
                pen += f.h_advance(id);
            }
        }
    }

    fn ensure() {
        super::ensure_font().unwrap();
    }

    /// The advance is the sum of the glyphs' advances and kerning, as plotters lays
    /// text out; the figures' label areas are sized by it.
    #[test]
    fn the_advance_is_plotters_layout_width() {
        ensure();
        for text in ["time t (s)", "10", "leg error e = l − l_d (mm)"] {
            let (_, adv) = rasterise(text, 14.0);
            let style = (super::FONT_FAMILY, 14).into_font();
            let (w, _) = style.box_size(text).unwrap();
            assert_eq!(adv as u32, w, "{text}");
        }
    }

    /// A figure drawn on the backend is a bitmap of twice the layout size each way:
    /// a one-pixel line covers two bitmap rows (horizontal) or columns (sloped, steep),
    /// a two-pixel line four, and a filled rectangle the blocks of the pixels plotters'
    /// bitmap fills (its lower right corner excluded).
    #[test]
    fn the_bitmap_is_twice_the_layout() {
        ensure();
        let (w, h) = (100u32, 50u32);
        let mut buf = vec![0u8; (w * h * 4 * 3) as usize];
        {
            let root = HiDpi::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).unwrap();
            root.draw(&PathElement::new(
                vec![(10, 20), (90, 20)],
                ShapeStyle {
                    color: BLACK.to_rgba(),
                    filled: false,
                    stroke_width: 1,
                },
            ))
            .unwrap();
            root.draw(&PathElement::new(
                vec![(10, 40), (90, 40)],
                ShapeStyle {
                    color: BLACK.to_rgba(),
                    filled: false,
                    stroke_width: 2,
                },
            ))
            .unwrap();
            root.draw(&PathElement::new(
                vec![(5, 0), (7, 49)],
                ShapeStyle {
                    color: BLACK.to_rgba(),
                    filled: false,
                    stroke_width: 1,
                },
            ))
            .unwrap();
            root.draw(&Rectangle::new([(95, 5), (96, 6)], BLACK.filled()))
                .unwrap();
            root.present().unwrap();
        }
        let dark = |x: u32, y: u32| buf[((y * 2 * w + x) * 3) as usize] < 128;
        let rows = |x: u32| (0..2 * h).filter(|&y| dark(x, y)).collect::<Vec<u32>>();
        assert_eq!(rows(100), vec![40, 41, 79, 80, 81, 82]);
        let cols = |y: u32| (0..2 * w).filter(|&x| dark(x, y)).collect::<Vec<u32>>();
        assert_eq!(cols(50).len(), 2, "{:?}", cols(50));
        assert_eq!(rows(190), vec![10, 11]);
        assert_eq!(cols(10).iter().filter(|&&x| x >= 180).count(), 2);
    }
}
