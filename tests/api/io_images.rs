//! Image-folder sources and PNG sinks: natural order, conversions, every dev sequence, and the
//! bad inputs (missing, empty, mixed sizes, corrupt and truncated files).

use std::path::Path;

use brushflow::frame::{Frame, Rational};
use brushflow::io::images::{list_images, read_image, ImageSequence, PngSequence};
use brushflow::io::{open_sink, open_source, Limits, Sink, SinkOptions, Source, SourceOptions};

fn quiet() -> SourceOptions {
    SourceOptions {
        warnings: false,
        ..SourceOptions::default()
    }
}

fn save_rgb(path: &Path, w: u32, h: u32, seed: u8) {
    image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x as u8).wrapping_mul(7) ^ seed,
            (y as u8).wrapping_mul(3),
            seed,
        ])
    })
    .save(path)
    .unwrap();
}

fn collect(src: impl Iterator<Item = brushflow::Result<Frame>>) -> (Vec<Frame>, Option<String>) {
    let mut frames = Vec::new();
    for item in src {
        match item {
            Ok(f) => frames.push(f),
            Err(e) => return (frames, Some(e.to_string())),
        }
    }
    (frames, None)
}

#[test]
fn natural_sort_orders_numbers_by_value() {
    let dir = tempfile::tempdir().unwrap();
    for (i, name) in [
        "10.png",
        "2.png",
        "1.png",
        "frame_0010.png",
        "frame_0002.png",
    ]
    .iter()
    .enumerate()
    {
        save_rgb(&dir.path().join(name), 4, 4, i as u8);
    }
    std::fs::write(dir.path().join("notes.txt"), "not an image").unwrap();
    std::fs::write(dir.path().join(".hidden.png"), "skipped").unwrap();
    let names: Vec<String> = list_images(dir.path())
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "1.png",
            "2.png",
            "10.png",
            "frame_0002.png",
            "frame_0010.png"
        ]
    );
    let src = ImageSequence::open(dir.path(), &quiet()).unwrap();
    assert_eq!(src.info().frames, Some(5));
    let (frames, err) = collect(src);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(frames[2].index, 2);
    assert_eq!(frames[2].pts, Rational::new(2, 25).unwrap());
}

#[test]
fn every_format_and_conversion_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    save_rgb(&d.join("01.png"), 6, 5, 1);
    save_rgb(&d.join("02.jpg"), 6, 5, 2);
    save_rgb(&d.join("03.bmp"), 6, 5, 3);
    save_rgb(&d.join("04.tiff"), 6, 5, 4);
    save_rgb(&d.join("05.webp"), 6, 5, 5);
    image::GrayImage::from_fn(6, 5, |x, _| image::Luma([x as u8 * 40]))
        .save(d.join("06.png"))
        .unwrap();
    image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(6, 5, |x, _| {
        image::Rgb([x as u16 * 10000, 0, 65535])
    })
    .save(d.join("07.png"))
    .unwrap();
    image::RgbaImage::from_fn(6, 5, |x, _| image::Rgba([10, 20, 30, x as u8 * 50]))
        .save(d.join("08.png"))
        .unwrap();
    let (frames, err) = collect(ImageSequence::open(d, &quiet()).unwrap());
    assert!(err.is_none(), "{err:?}");
    assert_eq!(frames.len(), 8);
    for f in &frames {
        assert_eq!(f.size(), (6, 5));
    }
    // Gray -> equal channels; 16-bit -> high byte; RGBA -> RGB with alpha kept aside.
    assert_eq!(frames[5].rgb.get_pixel(2, 0).0, [80, 80, 80]);
    assert_eq!(frames[6].rgb.get_pixel(1, 0).0, [39, 0, 255]);
    assert_eq!(frames[7].rgb.get_pixel(3, 0).0, [10, 20, 30]);
    let alpha = frames[7].alpha.as_ref().expect("alpha kept");
    assert_eq!(alpha.get_pixel(3, 0)[0], 150);
    assert!(frames[0].alpha.is_none());
    // PNG decodes are lossless.
    let direct = image::open(d.join("01.png")).unwrap().to_rgb8();
    assert_eq!(frames[0].rgb.as_raw(), direct.as_raw());
}

#[test]
fn nonexistent_path_is_an_error() {
    let e = open_source(Path::new("/no/such/folder/anywhere"), &quiet())
        .err()
        .expect("missing path accepted")
        .to_string();
    assert!(e.contains("/no/such/folder/anywhere"), "{e}");
    let e = open_source(Path::new("/no/such/clip.y4m"), &quiet())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("/no/such/clip.y4m"), "{e}");
    let e = open_source(Path::new("/no/such/clip.mp4"), &quiet())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("/no/such/clip.mp4"), "{e}");
}

#[test]
fn empty_folder_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("readme.txt"), "no images here").unwrap();
    let e = ImageSequence::open(dir.path(), &quiet())
        .err()
        .expect("empty folder accepted")
        .to_string();
    assert!(e.contains("no image files"), "{e}");
}

#[test]
fn frames_of_different_sizes_name_both_files_and_sizes() {
    let dir = tempfile::tempdir().unwrap();
    save_rgb(&dir.path().join("0001.png"), 8, 6, 0);
    save_rgb(&dir.path().join("0002.png"), 8, 6, 1);
    save_rgb(&dir.path().join("0003.png"), 9, 6, 2);
    let (frames, err) = collect(ImageSequence::open(dir.path(), &quiet()).unwrap());
    assert_eq!(frames.len(), 2, "frames before the bad one are delivered");
    let e = err.expect("size mismatch accepted");
    assert!(
        e.contains("0001.png") && e.contains("8x6") && e.contains("0003.png") && e.contains("9x6"),
        "{e}"
    );
}

#[test]
fn corrupt_and_truncated_files_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    save_rgb(&d.join("good.png"), 16, 16, 0);
    // Truncated PNG: half of a valid file.
    let png = std::fs::read(d.join("good.png")).unwrap();
    std::fs::write(d.join("cut.png"), &png[..png.len() / 2]).unwrap();
    // Truncated JPEG.
    save_rgb(&d.join("good.jpg"), 32, 32, 0);
    let jpg = std::fs::read(d.join("good.jpg")).unwrap();
    std::fs::write(d.join("cut.jpg"), &jpg[..jpg.len() / 3]).unwrap();
    // Not an image at all.
    std::fs::write(d.join("junk.png"), b"this is not a png file at all").unwrap();
    for name in ["cut.png", "cut.jpg", "junk.png"] {
        let e = read_image(&d.join(name), &Limits::default())
            .err()
            .unwrap_or_else(|| panic!("{name} accepted"))
            .to_string();
        assert!(e.contains(name), "{name}: {e}");
    }
    // Inside a sequence: the error arrives after the good frames and names the file.
    let seq = tempfile::tempdir().unwrap();
    std::fs::copy(d.join("good.png"), seq.path().join("1.png")).unwrap();
    std::fs::copy(d.join("cut.png"), seq.path().join("2.png")).unwrap();
    let (frames, err) = collect(ImageSequence::open(seq.path(), &quiet()).unwrap());
    assert_eq!(frames.len(), 1);
    assert!(err.unwrap().contains("2.png"));
}

#[test]
fn image_over_the_size_limit_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    save_rgb(&dir.path().join("wide.png"), 300, 2, 0);
    let limits = Limits {
        max_width: 256,
        ..Limits::default()
    };
    let e = read_image(&dir.path().join("wide.png"), &limits)
        .err()
        .expect("over-limit image accepted")
        .to_string();
    assert!(e.contains("wide.png"), "{e}");
}

#[test]
fn png_sink_writes_complete_numbered_frames_and_no_temporaries() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frames");
    let mut sink = PngSequence::create(&out, 5, 3).unwrap();
    assert!(!out.exists(), "the folder appears with the first frame");
    let img = image::RgbImage::from_fn(5, 3, |x, y| image::Rgb([x as u8 * 50, y as u8 * 80, 7]));
    for i in 0..3 {
        sink.write(&Frame::new(i, Rational::from_int(i), img.clone()))
            .unwrap();
    }
    // A frame of the wrong size is refused, nothing written for it.
    let bad = Frame::new(3, Rational::from_int(3), image::RgbImage::new(4, 3));
    assert!(sink.write(&bad).is_err());
    assert_eq!(Box::new(sink).finish().unwrap(), 3);
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let mut names = names;
    names.sort();
    assert_eq!(names, ["000001.png", "000002.png", "000003.png"]);
    let back = image::open(out.join("000002.png")).unwrap().to_rgb8();
    assert_eq!(back.as_raw(), img.as_raw());
}

#[test]
fn sink_refuses_to_overwrite_an_input() {
    let dir = tempfile::tempdir().unwrap();
    save_rgb(&dir.path().join("0001.png"), 4, 4, 0);
    let opts = SinkOptions {
        protect: vec![dir.path().to_path_buf()],
        ..SinkOptions::default()
    };
    for out in [
        dir.path().to_path_buf(),
        dir.path().join("sub"),
        dir.path().join("x.y4m"),
    ] {
        let e = open_sink(&out, 4, 4, None, &opts)
            .err()
            .expect("writing into the input accepted")
            .to_string();
        assert!(e.contains("overwrite the input"), "{e}");
    }
    let file = dir.path().join("0001.png");
    let opts = SinkOptions {
        protect: vec![file.clone()],
        ..SinkOptions::default()
    };
    assert!(open_sink(&file, 4, 4, None, &opts).is_err());
}

#[test]
fn every_dev_sequence_is_read() {
    let dev = require_dev!();
    let mut seen = 0;
    let mut dirs: Vec<_> = std::fs::read_dir(dev.join("sequences"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    for dir in dirs {
        let files = list_images(&dir).unwrap();
        let src = ImageSequence::open(&dir, &quiet()).unwrap();
        let (w, h) = (src.info().width, src.info().height);
        let (frames, err) = collect(src);
        assert!(err.is_none(), "{}: {err:?}", dir.display());
        assert_eq!(frames.len(), files.len(), "{}", dir.display());
        assert!(frames.len() >= 2);
        for (i, f) in frames.iter().enumerate() {
            assert_eq!(f.size(), (w, h));
            assert_eq!(f.index, i as u64);
        }
        // Frames are distinct (a sequence, not one picture repeated) and follow the file order.
        assert_ne!(frames[0].rgb.as_raw(), frames[1].rgb.as_raw());
        let direct = image::open(&files[1]).unwrap().to_rgb8();
        assert_eq!(frames[1].rgb.as_raw(), direct.as_raw());
        seen += 1;
    }
    assert!(seen >= 4, "expected the 4 dev sequences, saw {seen}");
}
