//! Pictures as PNG and SVG from one drawing: the embedded font (so a PNG renders the same
//! on a head node without fonts), the palette shared by the front and the views, and the
//! rendering of one drawing function to both files.

use anyhow::anyhow;
use plotters::prelude::*;
use std::sync::Once;

/// DejaVu Sans, under the Bitstream Vera licence (`assets/DejaVuSans.LICENSE`).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
pub const FAMILY: &str = "sans-serif";

/// The selected solutions' colours, in selection order (Okabe and Ito's palette, told apart
/// with every common colour-vision deficiency).
pub const PALETTE: [RGBColor; 5] = [
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(213, 94, 0),
    RGBColor(204, 121, 167),
];

pub fn colour(k: usize) -> RGBColor {
    PALETTE[k % PALETTE.len()]
}

pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a font this crate embeds; a failure here is a build defect.
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the embedded font does not parse"));
    });
}

pub fn error(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("drawing: {e}")
}

/// Renders `$draw` (an expression taking the drawing area) to `$stem.png` and `$stem.svg`.
macro_rules! render {
    ($stem:expr, $size:expr, $draw:expr) => {{
        $crate::report::figure::register_font();
        let stem: &std::path::Path = $stem;
        {
            let png = stem.with_extension("png");
            let root = plotters::prelude::BitMapBackend::new(&png, $size).into_drawing_area();
            $draw(&root)?;
            root.present().map_err($crate::report::figure::error)?;
        }
        {
            let svg = stem.with_extension("svg");
            let root = plotters::prelude::SVGBackend::new(&svg, $size).into_drawing_area();
            $draw(&root)?;
            root.present().map_err($crate::report::figure::error)?;
        }
        anyhow::Ok(())
    }};
}
pub(crate) use render;
