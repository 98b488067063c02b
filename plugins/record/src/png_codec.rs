//! PNG for the 8-bit images (the ultrasound frame, the wrist camera's colour): lossless, so a frame
//! read back equals the frame recorded, and deterministic, so an episode recorded twice is the same
//! file. Two efforts ([`PngEffort`]); their size and time per frame are in README's recording section.

use crate::messages::{Image, Pixels};

/// How hard the encoder works (the decoded image is the same).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PngEffort {
    /// The `png` crate's fast deflate with adaptive row filters: 45 kB and 0.14 ms for a 256 x 256
    /// B-mode frame.
    #[default]
    Fast,
    /// Its balanced deflate with the `Sub` filter (speckle's best): 41.6 kB (-8 %) and 2.3 ms for the
    /// B-mode frame, 1.7 kB instead of 2.2 kB for the wrist camera's colour (fast and adaptive
    /// filters for colour, which zstd then shrinks further, made the 200-demonstration training set
    /// 2.8 MB larger).
    Compact,
}

/// The PNG of an 8-bit image; `None` for depth (PNG has no 32-bit float) or a buffer that does not
/// match its size.
pub fn encode(image: &Image, effort: PngEffort) -> Option<Vec<u8>> {
    let (colour, pixels) = match &image.pixels {
        Pixels::Mono8(p) => (png::ColorType::Grayscale, p),
        Pixels::Rgb8(p) => (png::ColorType::Rgb, p),
        Pixels::Depth32F(_) => return None,
    };
    let mut out = Vec::with_capacity(pixels.len() / 2);
    let mut encoder = png::Encoder::new(&mut out, image.width, image.height);
    encoder.set_color(colour);
    encoder.set_depth(png::BitDepth::Eight);
    let (compression, filter) = match effort {
        PngEffort::Fast => (png::Compression::Fast, png::Filter::Adaptive),
        PngEffort::Compact => (png::Compression::Balanced, png::Filter::Sub),
    };
    encoder.set_compression(compression);
    encoder.set_filter(filter);
    let mut writer = encoder.write_header().ok()?;
    writer.write_image_data(pixels).ok()?;
    writer.finish().ok()?;
    Some(out)
}

/// The image a PNG holds, if it is an 8-bit grey or RGB one (what [`encode`] writes).
pub fn decode(data: &[u8]) -> Option<Image> {
    let decoder = png::Decoder::new(std::io::Cursor::new(data));
    let mut reader = decoder.read_info().ok()?;
    let mut buf = vec![0; reader.output_buffer_size()?];
    let info = reader.next_frame(&mut buf).ok()?;
    if info.bit_depth != png::BitDepth::Eight {
        return None;
    }
    buf.truncate(info.buffer_size());
    let pixels = match info.color_type {
        png::ColorType::Grayscale => Pixels::Mono8(buf),
        png::ColorType::Rgb => Pixels::Rgb8(buf),
        _ => return None,
    };
    Some(Image {
        width: info.width,
        height: info.height,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_and_colour_read_back_exactly() {
        for pixels in [
            Pixels::Mono8((0..48u32).map(|k| (k * 37 % 256) as u8).collect()),
            Pixels::Rgb8((0..144u32).map(|k| (k * 11 % 256) as u8).collect()),
        ] {
            let im = Image {
                width: 8,
                height: 6,
                pixels,
            };
            for effort in [PngEffort::Fast, PngEffort::Compact] {
                let png = encode(&im, effort).unwrap();
                assert_eq!(&png[1..4], b"PNG");
                assert_eq!(decode(&png).as_ref(), Some(&im));
            }
        }
    }

    #[test]
    fn depth_and_bad_bytes_are_refused() {
        let depth = Image {
            width: 1,
            height: 1,
            pixels: Pixels::Depth32F(vec![0.1]),
        };
        assert!(encode(&depth, PngEffort::Fast).is_none());
        let short = Image {
            width: 4,
            height: 4,
            pixels: Pixels::Mono8(vec![0; 3]),
        };
        assert!(encode(&short, PngEffort::Compact).is_none());
        assert!(decode(b"\x89PNG\r\n\x1a\n garbage").is_none());
        assert!(decode(&[]).is_none());
    }
}
