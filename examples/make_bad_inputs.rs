//! Writes tests/bad/: the damaged and awkward inputs of issue 22, each made from a fixed seed,
//! and `cases.tsv`, what `brushflow interp` must do with each (tests/cli/bad_inputs.rs walks
//! it). With `--fuzz-seeds DIR` it also writes the seed corpus of the fuzz targets
//! (`DIR/y4m`, `DIR/images`, `DIR/flo`, `DIR/cli`).
//!
//! ```sh
//! bash tools/make_bad_inputs.sh          # = cargo run --release --example make_bad_inputs -- tests/bad --fuzz-seeds fuzz/corpus
//! ```
//!
//! `cases.tsv` columns: case name, input (relative to tests/bad), extra arguments (space
//! separated, `-` for none), and the expectation: `refuse` followed by `;`-separated words the
//! message must hold (`a|b`: either), or `ok WxH N` (N complete PNGs of W x H), optionally
//! followed by `;`-separated words stderr must hold.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A small deterministic generator (64-bit LCG, high bits), so every case is the same bytes on
/// every run.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u8 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 56) as u8
    }
}

fn rgb(w: u32, h: u32, seed: u64) -> image::RgbImage {
    let mut g = Lcg(seed);
    image::RgbImage::from_fn(w, h, |x, y| {
        let n = g.next() / 8;
        image::Rgb([(x * 7) as u8 ^ n, (y * 11) as u8, (x + y) as u8 ^ n])
    })
}

fn encode(img: image::DynamicImage, format: image::ImageFormat) -> Vec<u8> {
    let mut v = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut v), format)
        .expect("encode");
    v
}

fn png_bytes(img: &image::RgbImage) -> Vec<u8> {
    encode(img.clone().into(), image::ImageFormat::Png)
}

fn jpeg_bytes(img: &image::RgbImage) -> Vec<u8> {
    let mut v = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut v, 90)
        .encode_image(img)
        .expect("jpeg");
    v
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn png_chunk(v: &mut Vec<u8>, kind: &[u8], data: &[u8]) {
    v.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    v.extend_from_slice(&body);
    v.extend_from_slice(&crc32(&body).to_be_bytes());
}

/// A PNG whose IHDR claims `w` x `h` (valid CRC) followed by a tiny IDAT and IEND: a size bomb.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut v = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    png_chunk(&mut v, b"IHDR", &ihdr);
    png_chunk(
        &mut v,
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    png_chunk(&mut v, b"IEND", &[]);
    v
}

/// The offset of the first chunk of `kind` in a PNG (at its length field).
fn chunk_at(png: &[u8], kind: &[u8]) -> usize {
    png.windows(4).position(|w| w == kind).expect("chunk") - 4
}

fn y4m_header(w: u32, h: u32, c: &str) -> Vec<u8> {
    format!("YUV4MPEG2 W{w} H{h} F25:1 Ip A1:1 C{c}\n").into_bytes()
}

/// A y4m stream of `frames` frames of `w` x `h` in chroma layout `c` (`444`, `420jpeg`,
/// `420p10`, ...) with noise samples.
fn y4m(w: u32, h: u32, c: &str, frames: usize) -> Vec<u8> {
    let (w, h) = (w as usize, h as usize);
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    let samples = match c {
        "444" | "444p10" => 3 * w * h,
        "mono" => w * h,
        _ => w * h + 2 * cw * ch,
    };
    let deep = c.ends_with("p10");
    let mut v = y4m_header(w as u32, h as u32, c);
    let mut g = Lcg(7);
    for _ in 0..frames {
        v.extend_from_slice(b"FRAME\n");
        for _ in 0..samples {
            let s = 16 + g.next() / 2;
            if deep {
                v.extend_from_slice(&((s as u16) << 2).to_le_bytes());
            } else {
                v.push(s);
            }
        }
    }
    v
}

/// A `.flo` file of `w` x `h` with small displacements.
fn flo(w: i32, h: i32) -> Vec<u8> {
    let mut v = 202021.25f32.to_le_bytes().to_vec();
    v.extend_from_slice(&w.to_le_bytes());
    v.extend_from_slice(&h.to_le_bytes());
    let mut g = Lcg(3);
    for _ in 0..(w.max(0) * h.max(0) * 2) {
        v.extend_from_slice(&((g.next() as f32 - 128.0) / 16.0).to_le_bytes());
    }
    v
}

struct Out {
    root: PathBuf,
    cases: String,
}

impl Out {
    /// A folder case: `files` in `root/name/`.
    fn folder(&mut self, name: &str, files: &[(&str, Vec<u8>)], args: &str, expect: &str) {
        let d = self.root.join(name);
        std::fs::create_dir_all(&d).expect("folder");
        for (n, bytes) in files {
            std::fs::write(d.join(n), bytes).expect("write");
        }
        self.case(name, name, args, expect);
    }

    /// A file case: `root/file`.
    fn file(&mut self, name: &str, file: &str, bytes: &[u8], args: &str, expect: &str) {
        std::fs::write(self.root.join(file), bytes).expect("write");
        self.case(name, file, args, expect);
    }

    fn case(&mut self, name: &str, input: &str, args: &str, expect: &str) {
        let args = if args.is_empty() { "-" } else { args };
        writeln!(self.cases, "{name}\t{input}\t{args}\t{expect}").expect("fmt");
    }
}

/// Files `1.<ext>`, `2.<ext>`, `3.<ext>` made by `f(1)`, `f(2)`, `f(3)`.
fn three(f: &dyn Fn(u64) -> Vec<u8>, ext: &str) -> Vec<(String, Vec<u8>)> {
    (1..=3).map(|i| (format!("{i}.{ext}"), f(i))).collect()
}

fn refs(v: &[(String, Vec<u8>)]) -> Vec<(&str, Vec<u8>)> {
    v.iter().map(|(n, b)| (n.as_str(), b.clone())).collect()
}

fn write_cases(root: &Path) {
    let _ = std::fs::remove_dir_all(root);
    std::fs::create_dir_all(root).expect("tests/bad");
    let mut o = Out {
        root: root.to_path_buf(),
        cases: String::from(
            "# case\tinput\targs\texpect (written by examples/make_bad_inputs.rs)\n",
        ),
    };
    let good = png_bytes(&rgb(24, 16, 3));
    let jpeg = jpeg_bytes(&rgb(24, 16, 4));
    assert_eq!(jpeg[jpeg.len() - 2..], [0xFF, 0xD9]);
    let mut g = Lcg(22);
    let garbage: Vec<u8> = (0..3000).map(|_| g.next()).collect();
    let mut bad_crc = good.clone();
    let idat = chunk_at(&bad_crc, b"IDAT");
    let len = u32::from_be_bytes(bad_crc[idat..idat + 4].try_into().expect("4")) as usize;
    bad_crc[idat + 8 + len] ^= 0x55; // first byte of the IDAT's CRC
    let two_good = |bad_name: &'static str, bad: Vec<u8>| {
        vec![
            ("1.png", png_bytes(&rgb(24, 16, 1))),
            ("2.png", png_bytes(&rgb(24, 16, 2))),
            (bad_name, bad),
        ]
    };
    let jpeg_dir = |bad: Vec<u8>| {
        vec![
            ("1.jpg", jpeg.clone()),
            ("2.jpg", jpeg_bytes(&rgb(24, 16, 5))),
            ("3.jpg", bad),
        ]
    };

    // Damaged image folders: refused, naming the file and the cause.
    let png_cases: Vec<(&str, Vec<u8>, &str)> = vec![
        (
            "png_truncated",
            good[..good.len() / 2].to_vec(),
            "3.png;end of file",
        ),
        (
            "png_no_iend",
            good[..good.len() - 12].to_vec(),
            "3.png;end of file|IEND",
        ),
        ("png_zero_bytes", Vec::new(), "3.png;end of file"),
        ("png_garbage", garbage.clone(), "3.png;signature"),
        ("png_bad_crc", bad_crc, "3.png;CRC"),
        (
            "png_other_size",
            png_bytes(&rgb(20, 16, 6)),
            "3.png;20x16;24x16",
        ),
        (
            "png_size_bomb",
            png_claiming(100_000, 100_000),
            "3.png;limit",
        ),
        (
            "png_size_bomb_pixels",
            png_claiming(16_384, 16_384),
            "3.png;limit",
        ),
        (
            "not_an_image",
            b"this is a text file\n".to_vec(),
            "3.png;signature",
        ),
    ];
    for (name, bad, want) in png_cases {
        o.folder(name, &two_good("3.png", bad), "", &format!("refuse {want}"));
    }
    o.folder(
        "png_size_bomb_first",
        &[
            ("1.png", png_claiming(60_000, 60_000)),
            ("2.png", good.clone()),
        ],
        "",
        "refuse 1.png;60000x60000;over the limit",
    );
    o.folder(
        "png_zero_size",
        &[("1.png", png_claiming(0, 16)), ("2.png", good.clone())],
        "",
        "refuse 1.png",
    );
    o.folder(
        "jpeg_truncated",
        &jpeg_dir(jpeg[..jpeg.len() * 2 / 3].to_vec()),
        "",
        "refuse 3.jpg;Not enough bytes|truncated",
    );
    // Cut inside the entropy-coded scan, a few bytes before the end: the decoder fills the
    // rest in; the missing end marker gives it away.
    o.folder(
        "jpeg_cut_in_scan",
        &jpeg_dir(jpeg[..jpeg.len() - 24].to_vec()),
        "",
        "refuse 3.jpg;Not enough bytes|FF D9",
    );
    o.folder(
        "jpeg_no_eoi",
        &jpeg_dir(jpeg[..jpeg.len() - 2].to_vec()),
        "",
        "refuse 3.jpg;FF D9",
    );
    // (git keeps no empty folder: a hidden file, which the source skips as it skips all)
    o.folder(
        "empty_folder",
        &[(".gitkeep", Vec::new())],
        "",
        "refuse empty_folder;no image files",
    );
    o.folder(
        "only_hidden_and_text",
        &[(".1.png", good.clone()), ("notes.txt", b"x".to_vec())],
        "",
        "refuse only_hidden_and_text;no image files",
    );

    // --keep-going: a damaged frame is held (the one before it repeated), counted in the
    // summary; a folder whose every frame is damaged is still refused.
    o.folder(
        "keep_going_png_garbage",
        &[
            ("1.png", png_bytes(&rgb(24, 16, 1))),
            ("2.png", garbage.clone()),
            ("3.png", png_bytes(&rgb(24, 16, 3))),
        ],
        "--keep-going --dedup off",
        "ok 24x16 5;2.png;held;damaged frames: 1",
    );
    o.folder(
        "keep_going_first_damaged",
        &[
            ("1.png", good[..good.len() / 2].to_vec()),
            ("2.png", png_bytes(&rgb(24, 16, 2))),
            ("3.png", png_bytes(&rgb(24, 16, 3))),
        ],
        "--keep-going --dedup off",
        "ok 24x16 5;1.png;damaged frames: 1",
    );
    o.folder(
        "keep_going_other_size",
        &two_good("3.png", png_bytes(&rgb(20, 16, 6))),
        "--keep-going --dedup off",
        "ok 24x16 5;3.png;20x16;damaged frames: 1",
    );
    o.folder(
        "keep_going_all_damaged",
        &[("1.png", garbage.clone()), ("2.png", b"nope".to_vec())],
        "--keep-going",
        "refuse 1.png|2.png",
    );

    // Damaged or odd y4m streams.
    let mut long_line = b"YUV4MPEG2 W4 H4 F25:1 X".to_vec();
    long_line.resize(5000, b'A');
    let mut bad_marker = y4m(8, 6, "444", 2);
    bad_marker.extend_from_slice(b"FRAMX\n");
    bad_marker.extend_from_slice(&[0; 144]);
    let y4m_cases: Vec<(&str, Vec<u8>, &str, &str)> = vec![
        (
            "y4m_bad_signature",
            b"YUV4MPEG3 W4 H4 F25:1\nFRAME\n".to_vec(),
            "",
            "YUV4MPEG2",
        ),
        (
            "y4m_bad_width",
            b"YUV4MPEG2 Wx H4 F25:1\n".to_vec(),
            "",
            "`Wx`",
        ),
        (
            "y4m_negative_height",
            b"YUV4MPEG2 W4 H-4 F25:1\n".to_vec(),
            "",
            "`H-4`",
        ),
        (
            "y4m_no_height",
            b"YUV4MPEG2 W4 F25:1\nFRAME\n".to_vec(),
            "",
            "lacks the required field H",
        ),
        (
            "y4m_no_rate",
            b"YUV4MPEG2 W4 H4\nFRAME\n".to_vec(),
            "",
            "lacks the required field F",
        ),
        (
            "y4m_zero_rate",
            b"YUV4MPEG2 W4 H4 F0:1\nFRAME\n".to_vec(),
            "",
            "zero",
        ),
        (
            "y4m_rate_no_den",
            b"YUV4MPEG2 W4 H4 F25\nFRAME\n".to_vec(),
            "",
            "`F25`",
        ),
        (
            "y4m_zero_size",
            b"YUV4MPEG2 W0 H4 F25:1\n".to_vec(),
            "",
            "0x4",
        ),
        (
            "y4m_size_bomb",
            b"YUV4MPEG2 W99999999 H99999999 F25:1\nFRAME\n".to_vec(),
            "",
            "over the limit",
        ),
        (
            "y4m_size_bomb_pixels",
            b"YUV4MPEG2 W16384 H16384 F25:1\nFRAME\n".to_vec(),
            "",
            "over the limit of",
        ),
        (
            "y4m_interlaced",
            b"YUV4MPEG2 W4 H4 F25:1 It\nFRAME\n".to_vec(),
            "",
            "interlaced",
        ),
        (
            "y4m_chroma_411",
            b"YUV4MPEG2 W4 H4 F25:1 C411\nFRAME\n".to_vec(),
            "",
            "C411",
        ),
        (
            "y4m_depth_17",
            b"YUV4MPEG2 W4 H4 F25:1 C420p17\nFRAME\n".to_vec(),
            "",
            "8 to 16 bits",
        ),
        (
            "y4m_not_utf8",
            b"YUV4MPEG2 W4 H4 F25:1 X\xff\xfe\nFRAME\n".to_vec(),
            "",
            "not ASCII",
        ),
        (
            "y4m_header_too_long",
            long_line,
            "",
            "longer than 4096 bytes",
        ),
        (
            "y4m_header_no_newline",
            b"YUV4MPEG2 W4 H4 F25:1".to_vec(),
            "",
            "ends inside a header line",
        ),
        ("y4m_no_frames", y4m_header(8, 6, "444"), "", "no frames"),
        (
            "y4m_bad_frame_marker",
            bad_marker,
            "",
            "frame 2;`FRAME` marker",
        ),
        (
            "y4m_truncated_frame",
            {
                let mut v = y4m(8, 6, "444", 3);
                v.truncate(v.len() - 40);
                v
            },
            "",
            "frame 2;truncated",
        ),
        ("y4m_zero_bytes", Vec::new(), "", "empty stream"),
        (
            "y4m_garbage",
            garbage.clone(),
            "",
            "not a y4m stream|not ASCII",
        ),
    ];
    for (name, bytes, args, want) in y4m_cases {
        let file = format!("{name}.y4m");
        o.file(name, &file, &bytes, args, &format!("refuse {file};{want}"));
    }
    {
        let mut v = y4m(8, 6, "444", 3);
        v.truncate(v.len() - 40);
        o.file(
            "keep_going_y4m_truncated",
            "keep_going_y4m_truncated.y4m",
            &v,
            "--keep-going --dedup off",
            "ok 8x6 5;frame 2;held;damaged frames: 1",
        );
    }

    // Awkward but valid: complete outputs (3 frames at factor 2: 5 PNGs).
    let enc_png = |img: image::DynamicImage| encode(img, image::ImageFormat::Png);
    let awkward: Vec<(&str, Vec<(String, Vec<u8>)>, &str)> = vec![
        (
            "one_pixel",
            three(&|i| png_bytes(&rgb(1, 1, i)), "png"),
            "ok 1x1 5",
        ),
        (
            "odd_size",
            three(&|i| png_bytes(&rgb(7, 5, i)), "png"),
            "ok 7x5 5",
        ),
        (
            "one_row",
            three(&|i| png_bytes(&rgb(9, 1, i)), "png"),
            "ok 9x1 5",
        ),
        (
            "one_column",
            three(&|i| png_bytes(&rgb(1, 9, i)), "png"),
            "ok 1x9 5",
        ),
        (
            "gray",
            three(
                &|i| enc_png(image::DynamicImage::ImageRgb8(rgb(12, 10, i)).grayscale()),
                "png",
            ),
            "ok 12x10 5;gray converted",
        ),
        (
            "gray_alpha",
            three(
                &|i| {
                    enc_png(
                        image::DynamicImage::ImageRgb8(rgb(12, 10, i))
                            .grayscale()
                            .to_luma_alpha8()
                            .into(),
                    )
                },
                "png",
            ),
            "ok 12x10 5",
        ),
        (
            "rgba",
            three(
                &|i| {
                    enc_png(
                        image::DynamicImage::ImageRgb8(rgb(12, 10, i))
                            .to_rgba8()
                            .into(),
                    )
                },
                "png",
            ),
            "ok 12x10 5;alpha",
        ),
        (
            "sixteen_bit",
            three(
                &|i| {
                    enc_png(
                        image::DynamicImage::ImageRgb8(rgb(12, 10, i))
                            .to_rgb16()
                            .into(),
                    )
                },
                "png",
            ),
            "ok 12x10 5",
        ),
        (
            "sixteen_bit_rgba",
            three(
                &|i| {
                    enc_png(
                        image::DynamicImage::ImageRgb8(rgb(12, 10, i))
                            .to_rgba16()
                            .into(),
                    )
                },
                "png",
            ),
            "ok 12x10 5",
        ),
        (
            "jpeg",
            three(&|i| jpeg_bytes(&rgb(16, 8, i)), "jpg"),
            "ok 16x8 5",
        ),
        (
            "bmp",
            three(
                &|i| encode(rgb(6, 5, i).into(), image::ImageFormat::Bmp),
                "bmp",
            ),
            "ok 6x5 5",
        ),
    ];
    for (name, files, expect) in awkward {
        o.folder(name, &refs(&files), "", expect);
    }
    let y4m_ok: Vec<(&str, Vec<u8>, &str)> = vec![
        ("y4m_odd", y4m(5, 3, "444", 3), "ok 5x3 5"),
        ("y4m_1x1_420", y4m(1, 1, "420jpeg", 3), "ok 1x1 5"),
        ("y4m_odd_420", y4m(7, 5, "420jpeg", 3), "ok 7x5 5"),
        ("y4m_gray", y4m(6, 4, "mono", 3), "ok 6x4 5"),
        ("y4m_10bit_odd", y4m(5, 3, "420p10", 3), "ok 5x3 5"),
        ("y4m_one_frame", y4m(4, 4, "444", 1), "ok 4x4 1"),
        // An unknown tag that starts with a two-byte character (fuzzing found the panic).
        (
            "y4m_non_ascii_tag",
            {
                let v = y4m(4, 4, "444", 3);
                let nl = v.iter().position(|&c| c == b'\n').expect("header");
                [&v[..nl], " \u{428}4 \u{e9}t\u{e9}".as_bytes(), &v[nl..]].concat()
            },
            "ok 4x4 5",
        ),
    ];
    for (name, bytes, expect) in y4m_ok {
        o.file(name, &format!("{name}.y4m"), &bytes, "", expect);
    }
    std::fs::write(root.join("cases.tsv"), o.cases).expect("cases.tsv");
}

/// The seed corpus of the fuzz targets: a few small valid and damaged inputs each.
fn write_fuzz_seeds(dir: &Path) {
    let put = |target: &str, name: &str, bytes: &[u8]| {
        let d = dir.join(target);
        std::fs::create_dir_all(&d).expect("seed folder");
        std::fs::write(d.join(name), bytes).expect("seed");
    };
    put("y4m", "444", &y4m(4, 3, "444", 2));
    put("y4m", "420", &y4m(5, 3, "420jpeg", 2));
    put("y4m", "mono", &y4m(4, 2, "mono", 1));
    put("y4m", "10bit", &y4m(3, 3, "420p10", 1));
    put(
        "y4m",
        "tags",
        b"YUV4MPEG2 W2 H2 F30000:1001 Ip A1:1 C420mpeg2 XCOLORRANGE=FULL XCOLORMATRIX=BT709\nFRAME\n\x10\x20\x30\x40\x80\x80\nFRAME Ixyz\n\x10\x20\x30\x40\x80\x80\n",
    );
    // Images: the first byte picks the extension (index into IMAGE_EXTENSIONS: png jpg jpeg
    // bmp tif tiff webp).
    let img = rgb(5, 4, 9);
    let with = |pick: u8, bytes: Vec<u8>| {
        let mut v = vec![pick];
        v.extend(bytes);
        v
    };
    put("images", "png", &with(0, png_bytes(&img)));
    put("images", "jpg", &with(1, jpeg_bytes(&img)));
    put(
        "images",
        "bmp",
        &with(3, encode(img.clone().into(), image::ImageFormat::Bmp)),
    );
    put(
        "images",
        "tif",
        &with(4, encode(img.clone().into(), image::ImageFormat::Tiff)),
    );
    put(
        "images",
        "webp",
        &with(6, encode(img.clone().into(), image::ImageFormat::WebP)),
    );
    put(
        "images",
        "png16_rgba",
        &with(
            0,
            encode(
                image::DynamicImage::ImageRgb8(img.clone())
                    .to_rgba16()
                    .into(),
                image::ImageFormat::Png,
            ),
        ),
    );
    let mut two = with(0, png_bytes(&img));
    two.extend_from_slice(b"NEXT");
    two.extend(png_bytes(&rgb(4, 4, 1)));
    put("images", "two_sizes", &two);
    put("flo", "3x2", &flo(3, 2));
    put("flo", "1x1", &flo(1, 1));
    put("cli", "fps", b"60\n24000/1001");
    put("cli", "decimal", b"29.97\n25:1");
    put("cli", "size", b"640x480\nYUYV");
    put("cli", "list", b"aa,select, rigidity");
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(args.first().map(String::as_str).unwrap_or("tests/bad"));
    write_cases(&root);
    if let Some(i) = args.iter().position(|a| a == "--fuzz-seeds") {
        let dir = PathBuf::from(args.get(i + 1).expect("--fuzz-seeds DIR"));
        write_fuzz_seeds(&dir);
    }
    println!("wrote {}", root.display());
}
