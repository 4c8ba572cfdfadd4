//! Raw video buffers <-> brushflow frames: RGB, RGBx, RGBA, I420 and NV12, any size, strides
//! from the mapped frame (GstVideoMeta included), YUV matrix and range from the caps'
//! colorimetry. The YUV <-> RGB conversions are the library's (`brushflow::io::y4m`), so an
//! in-between written as I420 is what `brushflow interp` writes to a y4m of that layout.

use std::sync::Arc;

use brushflow::frame::{Chroma, Frame, Matrix, Range, Rational, YuvFormat, YuvPlanes};
use brushflow::io::y4m::{rgb_to_yuv, yuv_to_rgb};
use gst_video::prelude::*;

/// The pixel layouts the element takes and gives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    Rgb,
    Rgbx,
    Rgba,
    I420,
    Nv12,
}

/// The negotiated layout of one stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Format {
    pub layout: Layout,
    pub width: usize,
    pub height: usize,
    /// The YUV layout and conversion of I420 / NV12 (None for the RGB layouts).
    pub yuv: Option<YuvFormat>,
}

/// The caps' format names the element accepts, in template order.
pub const FORMATS: [gst_video::VideoFormat; 5] = [
    gst_video::VideoFormat::Rgb,
    gst_video::VideoFormat::Rgbx,
    gst_video::VideoFormat::Rgba,
    gst_video::VideoFormat::I420,
    gst_video::VideoFormat::Nv12,
];

/// The layout of `info`, or why it is refused.
pub fn format_of(info: &gst_video::VideoInfo) -> Result<Format, String> {
    if info.is_interlaced() {
        return Err(format!(
            "interlaced video ({:?}) is not supported: put `deinterlace` before brushflowinterp",
            info.interlace_mode()
        ));
    }
    let layout = match info.format() {
        gst_video::VideoFormat::Rgb => Layout::Rgb,
        gst_video::VideoFormat::Rgbx => Layout::Rgbx,
        gst_video::VideoFormat::Rgba => Layout::Rgba,
        gst_video::VideoFormat::I420 => Layout::I420,
        gst_video::VideoFormat::Nv12 => Layout::Nv12,
        f => {
            return Err(format!(
                "format {f:?} is not supported (expected RGB, RGBx, RGBA, I420 or NV12)"
            ))
        }
    };
    let (width, height) = (info.width() as usize, info.height() as usize);
    let yuv = matches!(layout, Layout::I420 | Layout::Nv12).then(|| {
        let c = info.colorimetry();
        YuvFormat {
            width,
            height,
            chroma: if info
                .chroma_site()
                .contains(gst_video::VideoChromaSite::H_COSITED)
            {
                Chroma::C420Mpeg2
            } else {
                Chroma::C420Jpeg
            },
            matrix: match c.matrix() {
                gst_video::VideoColorMatrix::Bt709 => Matrix::Bt709,
                _ => Matrix::Bt601,
            },
            range: match c.range() {
                gst_video::VideoColorRange::Range0_255 => Range::Full,
                _ => Range::Limited,
            },
        }
    });
    Ok(Format {
        layout,
        width,
        height,
        yuv,
    })
}

fn plane<'a>(
    frame: &'a gst_video::VideoFrameRef<&gst::BufferRef>,
    i: u32,
) -> Result<(&'a [u8], usize), String> {
    let data = frame
        .plane_data(i)
        .map_err(|e| format!("plane {i} of the input buffer: {e}"))?;
    Ok((data, frame.plane_stride()[i as usize] as usize))
}

/// Copies `rows` rows of `row` bytes out of a strided plane.
fn unstride(
    data: &[u8],
    stride: usize,
    row: usize,
    rows: usize,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    for y in 0..rows {
        let line = data
            .get(y * stride..y * stride + row)
            .ok_or_else(|| format!("plane shorter than {rows} rows of stride {stride}"))?;
        out.extend_from_slice(line);
    }
    Ok(())
}

/// The input buffer as a brushflow frame (index and time given).
pub fn to_frame(
    buffer: &gst::BufferRef,
    info: &gst_video::VideoInfo,
    fmt: &Format,
    index: u64,
    pts: Rational,
) -> Result<Frame, String> {
    let vf = gst_video::VideoFrameRef::from_buffer_ref_readable(buffer, info)
        .map_err(|e| format!("cannot map the input buffer: {e}"))?;
    let (w, h) = (fmt.width, fmt.height);
    let size_err = || format!("buffer does not hold a {w}x{h} frame");
    match fmt.layout {
        Layout::Rgb | Layout::Rgbx | Layout::Rgba => {
            let (data, stride) = plane(&vf, 0)?;
            let bpp = if fmt.layout == Layout::Rgb { 3 } else { 4 };
            let mut rgb = Vec::with_capacity(w * h * 3);
            let mut alpha = (fmt.layout == Layout::Rgba).then(|| Vec::with_capacity(w * h));
            for y in 0..h {
                let line = data
                    .get(y * stride..y * stride + w * bpp)
                    .ok_or_else(size_err)?;
                if bpp == 3 {
                    rgb.extend_from_slice(line);
                } else {
                    for px in line.chunks_exact(4) {
                        rgb.extend_from_slice(&px[..3]);
                        if let Some(a) = &mut alpha {
                            a.push(px[3]);
                        }
                    }
                }
            }
            let img = image::RgbImage::from_raw(w as u32, h as u32, rgb).ok_or_else(size_err)?;
            let mut frame = Frame::new(index, pts, img);
            if let Some(a) = alpha {
                frame.alpha = Some(Arc::new(
                    image::GrayImage::from_raw(w as u32, h as u32, a).ok_or_else(size_err)?,
                ));
            }
            Ok(frame)
        }
        Layout::I420 | Layout::Nv12 => {
            let format = fmt.yuv.expect("YUV layouts have a YUV format");
            let (cw, ch) = format.chroma.chroma_size(w, h);
            let mut data = Vec::with_capacity(format.chroma.frame_bytes(w, h));
            let (y, ys) = plane(&vf, 0)?;
            unstride(y, ys, w, h, &mut data)?;
            if fmt.layout == Layout::I420 {
                for i in [1, 2] {
                    let (p, s) = plane(&vf, i)?;
                    unstride(p, s, cw, ch, &mut data)?;
                }
            } else {
                let (uv, s) = plane(&vf, 1)?;
                let mut cb = Vec::with_capacity(cw * ch);
                let mut cr = Vec::with_capacity(cw * ch);
                for row in 0..ch {
                    let line = uv.get(row * s..row * s + 2 * cw).ok_or_else(size_err)?;
                    for px in line.chunks_exact(2) {
                        cb.push(px[0]);
                        cr.push(px[1]);
                    }
                }
                data.extend_from_slice(&cb);
                data.extend_from_slice(&cr);
            }
            let planes = YuvPlanes { format, data };
            let rgb = yuv_to_rgb(&planes);
            let mut frame = Frame::new(index, pts, rgb);
            frame.yuv = Some(Arc::new(planes));
            Ok(frame)
        }
    }
}

/// A synthesized frame as an output buffer of `info`'s layout (standard strides).
pub fn from_frame(
    frame: &Frame,
    info: &gst_video::VideoInfo,
    fmt: &Format,
) -> Result<gst::Buffer, String> {
    let (w, h) = (fmt.width, fmt.height);
    if frame.size() != (w, h) {
        return Err(format!(
            "output frame is {}x{}, the caps say {w}x{h}",
            frame.width(),
            frame.height()
        ));
    }
    let mut buffer =
        gst::Buffer::with_size(info.size()).map_err(|e| format!("cannot allocate: {e}"))?;
    {
        let buf = buffer.get_mut().expect("a new buffer is writable");
        let mut vf = gst_video::VideoFrameRef::from_buffer_ref_writable(buf, info)
            .map_err(|e| format!("cannot map the output buffer: {e}"))?;
        let rgb = frame.rgb.as_raw();
        match fmt.layout {
            Layout::Rgb | Layout::Rgbx | Layout::Rgba => {
                let stride = vf.plane_stride()[0] as usize;
                let data = vf.plane_data_mut(0).map_err(|e| e.to_string())?;
                let alpha = frame.alpha.as_ref().map(|a| a.as_raw());
                for y in 0..h {
                    let src = &rgb[y * w * 3..(y + 1) * w * 3];
                    if fmt.layout == Layout::Rgb {
                        data[y * stride..y * stride + w * 3].copy_from_slice(src);
                        continue;
                    }
                    let dst = &mut data[y * stride..y * stride + w * 4];
                    for (x, (d, s)) in dst.chunks_exact_mut(4).zip(src.chunks_exact(3)).enumerate()
                    {
                        d[..3].copy_from_slice(s);
                        d[3] = match (fmt.layout, alpha) {
                            (Layout::Rgba, Some(a)) => a[y * w + x],
                            _ => 255,
                        };
                    }
                }
            }
            Layout::I420 | Layout::Nv12 => {
                let format = fmt.yuv.expect("YUV layouts have a YUV format");
                let planes = rgb_to_yuv(&frame.rgb, format);
                let (cw, ch) = format.chroma.chroma_size(w, h);
                let restride =
                    |dst: &mut [u8], stride: usize, src: &[u8], row: usize, rows: usize| {
                        for y in 0..rows {
                            dst[y * stride..y * stride + row]
                                .copy_from_slice(&src[y * row..(y + 1) * row]);
                        }
                    };
                let strides: Vec<usize> = vf.plane_stride().iter().map(|&s| s as usize).collect();
                restride(
                    vf.plane_data_mut(0).map_err(|e| e.to_string())?,
                    strides[0],
                    planes.y(),
                    w,
                    h,
                );
                if fmt.layout == Layout::I420 {
                    restride(
                        vf.plane_data_mut(1).map_err(|e| e.to_string())?,
                        strides[1],
                        planes.cb(),
                        cw,
                        ch,
                    );
                    restride(
                        vf.plane_data_mut(2).map_err(|e| e.to_string())?,
                        strides[2],
                        planes.cr(),
                        cw,
                        ch,
                    );
                } else {
                    let (cb, cr) = (planes.cb(), planes.cr());
                    let data = vf.plane_data_mut(1).map_err(|e| e.to_string())?;
                    for y in 0..ch {
                        let line = &mut data[y * strides[1]..y * strides[1] + 2 * cw];
                        for x in 0..cw {
                            line[2 * x] = cb[y * cw + x];
                            line[2 * x + 1] = cr[y * cw + x];
                        }
                    }
                }
            }
        }
    }
    Ok(buffer)
}
