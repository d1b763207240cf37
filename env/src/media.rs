//! Encoding frames for people to look at: GIF animations and PNG screenshots straight
//! from 256x240 palette-index frames (the NES palette is the GIF's global palette).

use warpzone_emu::palette::NTSC_RGB;

/// Frame width in pixels.
pub const WIDTH: u16 = 256;
/// Frame height in pixels.
pub const HEIGHT: u16 = 240;

/// Why a frame could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum MediaError {
    /// The GIF encoder failed (including writing to the output).
    #[error("gif: {0}")]
    Gif(#[from] gif::EncodingError),
    /// The PNG encoder failed (including writing to the output).
    #[error("png: {0}")]
    Png(#[from] png::EncodingError),
    /// A frame is not 256x240 palette indices.
    #[error("frame has {got} pixels, expected {expected} (256x240 palette indices)")]
    FrameSize {
        /// Pixels in the frame given.
        got: usize,
        /// Pixels in a frame, `WIDTH * HEIGHT`.
        expected: usize,
    },
}

fn check(frame: &[u8]) -> Result<(), MediaError> {
    let expected = WIDTH as usize * HEIGHT as usize;
    if frame.len() != expected {
        return Err(MediaError::FrameSize {
            got: frame.len(),
            expected,
        });
    }
    Ok(())
}

/// Writes one frame as an RGB PNG.
pub fn write_png<W: std::io::Write>(out: W, indices: &[u8]) -> Result<(), MediaError> {
    check(indices)?;
    let mut enc = png::Encoder::new(out, WIDTH as u32, HEIGHT as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    let rgb: Vec<u8> = indices
        .iter()
        .flat_map(|&i| NTSC_RGB[(i & 63) as usize])
        .collect();
    w.write_image_data(&rgb)?;
    w.finish()?;
    Ok(())
}

/// Writes frames as a looping GIF, `delay_cs` hundredths of a second each.
pub fn write_gif<W: std::io::Write>(
    out: W,
    frames: &[Vec<u8>],
    delay_cs: u16,
) -> Result<(), MediaError> {
    let palette: Vec<u8> = NTSC_RGB.iter().flat_map(|c| c.iter().copied()).collect();
    let mut enc = gif::Encoder::new(out, WIDTH, HEIGHT, &palette)?;
    enc.set_repeat(gif::Repeat::Infinite)?;
    for fr in frames {
        check(fr)?;
        let px: Vec<u8> = fr.iter().map(|i| i & 63).collect();
        let mut frame = gif::Frame::from_indexed_pixels(WIDTH, HEIGHT, px, None);
        frame.delay = delay_cs;
        enc.write_frame(&frame)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_and_gif_have_their_magic_and_reject_bad_sizes() {
        let f = vec![0x22u8; 256 * 240];
        let mut png_bytes = Vec::new();
        write_png(&mut png_bytes, &f).unwrap();
        assert_eq!(&png_bytes[1..4], b"PNG");
        let mut gif_bytes = Vec::new();
        write_gif(&mut gif_bytes, &[f.clone(), f], 5).unwrap();
        assert_eq!(&gif_bytes[..6], b"GIF89a");
        assert!(matches!(
            write_png(Vec::new(), &[0u8; 10]),
            Err(MediaError::FrameSize { .. })
        ));
    }
}
