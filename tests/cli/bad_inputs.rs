//! Damaged and awkward inputs (issue 22): each case is written from a fixed seed into a scratch
//! folder and run through `brushflow interp` to an image-folder output. A refused input exits
//! with status 1 and a message naming the file and the cause, and leaves nothing under the
//! output name (no folder, no temporary sibling); an accepted one gives the complete output.
//! Also the all-or-nothing output folder: a non-empty folder is refused without `--overwrite`,
//! a failed `--overwrite` run keeps the old folder, a successful one replaces it, segments add
//! their frames to one folder, and after a SIGKILL only the temporary is left, which the next
//! run to the same output removes or reuses.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use crate::support::cli::{leftovers, scratch, BIN};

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

fn png_bytes(img: &image::RgbImage) -> Vec<u8> {
    let mut v = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut v), image::ImageFormat::Png)
        .unwrap();
    v
}

fn jpeg_bytes(img: &image::RgbImage) -> Vec<u8> {
    let mut v = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut v, 90)
        .encode_image(img)
        .unwrap();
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

/// A PNG whose IHDR claims `w` x `h` (valid CRC) followed by a tiny IDAT and IEND: a size bomb.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut v = b"\x89PNG\r\n\x1a\n".to_vec();
    let chunk = |v: &mut Vec<u8>, kind: &[u8], data: &[u8]| {
        v.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        v.extend_from_slice(&body);
        v.extend_from_slice(&crc32(&body).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(&mut v, b"IHDR", &ihdr);
    chunk(
        &mut v,
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    chunk(&mut v, b"IEND", &[]);
    v
}

/// The offset of the first chunk of `kind` in a PNG (at its length field).
fn chunk_at(png: &[u8], kind: &[u8]) -> usize {
    png.windows(4).position(|w| w == kind).unwrap() - 4
}

fn y4m_header(w: u32, h: u32) -> Vec<u8> {
    format!("YUV4MPEG2 W{w} H{h} F25:1 Ip A1:1 C444\n").into_bytes()
}

fn y4m(w: u32, h: u32, frames: usize) -> Vec<u8> {
    let mut v = y4m_header(w, h);
    let mut g = Lcg(7);
    for _ in 0..frames {
        v.extend_from_slice(b"FRAME\n");
        v.extend((0..w * h * 3).map(|_| 16 + g.next() / 2));
    }
    v
}

/// A folder `name` of `files` (name, bytes), in `root`.
fn folder(root: &Path, name: &str, files: &[(&str, Vec<u8>)]) -> PathBuf {
    let d = root.join(name);
    std::fs::create_dir_all(&d).unwrap();
    for (n, bytes) in files {
        std::fs::write(d.join(n), bytes).unwrap();
    }
    d
}

/// Two good frames of 24x16, then `bad` as the third.
fn two_good_then(root: &Path, name: &str, bad_name: &str, bad: Vec<u8>) -> PathBuf {
    folder(
        root,
        name,
        &[
            ("1.png", png_bytes(&rgb(24, 16, 1))),
            ("2.png", png_bytes(&rgb(24, 16, 2))),
            (bad_name, bad),
        ],
    )
}

fn interp(input: &Path, output: &Path, extra: &[&str]) -> Output {
    Command::new(BIN)
        .args(["interp", "-q", "--method", "blend", "-i"])
        .arg(input)
        .arg("-o")
        .arg(output)
        .args(extra)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn png_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Every file of `dir` is a complete PNG of `w` x `h`; returns how many there are.
fn complete_pngs(dir: &Path, w: u32, h: u32) -> usize {
    let names = png_names(dir);
    for n in &names {
        let img = image::open(dir.join(n)).unwrap_or_else(|e| panic!("{n}: {e}"));
        assert_eq!((img.width(), img.height()), (w, h), "{n}");
    }
    names.len()
}

#[test]
fn damaged_inputs_are_refused_naming_the_file_and_leave_no_output() {
    let root = scratch("bad_inputs");
    let good = png_bytes(&rgb(24, 16, 3));
    let jpeg = jpeg_bytes(&rgb(24, 16, 4));
    assert_eq!(jpeg[jpeg.len() - 2..], [0xFF, 0xD9]);
    let mut garbage = Vec::new();
    let mut g = Lcg(22);
    garbage.extend((0..3000).map(|_| g.next()));
    let mut bad_crc = good.clone();
    let idat = chunk_at(&bad_crc, b"IDAT");
    let len = u32::from_be_bytes(bad_crc[idat..idat + 4].try_into().unwrap()) as usize;
    bad_crc[idat + 8 + len] ^= 0x55; // first byte of the IDAT's CRC
    let jpeg_dir = |name: &str, bad: Vec<u8>| {
        folder(
            &root,
            name,
            &[
                ("1.jpg", jpeg.clone()),
                ("2.jpg", jpeg_bytes(&rgb(24, 16, 5))),
                ("3.jpg", bad),
            ],
        )
    };

    // (case, input, words the message must hold: the file and the cause)
    let cases: Vec<(&str, PathBuf, Vec<&str>)> = vec![
        (
            "png_truncated",
            two_good_then(
                &root,
                "png_truncated",
                "3.png",
                good[..good.len() / 2].to_vec(),
            ),
            vec!["3.png", "end of file"],
        ),
        (
            "png_no_iend",
            two_good_then(
                &root,
                "png_no_iend",
                "3.png",
                good[..good.len() - 12].to_vec(),
            ),
            vec!["3.png", "end of file|IEND"],
        ),
        (
            "png_zero_bytes",
            two_good_then(&root, "png_zero_bytes", "3.png", Vec::new()),
            vec!["3.png", "end of file"],
        ),
        (
            "png_garbage",
            two_good_then(&root, "png_garbage", "3.png", garbage.clone()),
            vec!["3.png", "signature"],
        ),
        (
            "png_bad_crc",
            two_good_then(&root, "png_bad_crc", "3.png", bad_crc),
            vec!["3.png", "CRC"],
        ),
        (
            "png_other_size",
            two_good_then(&root, "png_other_size", "3.png", png_bytes(&rgb(20, 16, 6))),
            vec!["3.png", "20x16", "24x16"],
        ),
        (
            "png_size_bomb",
            two_good_then(
                &root,
                "png_size_bomb",
                "3.png",
                png_claiming(100_000, 100_000),
            ),
            vec!["3.png", "limit"],
        ),
        (
            "png_size_bomb_first",
            folder(
                &root,
                "png_size_bomb_first",
                &[
                    ("1.png", png_claiming(60_000, 60_000)),
                    ("2.png", good.clone()),
                ],
            ),
            vec!["1.png", "60000x60000", "over the limit"],
        ),
        (
            "not_an_image",
            two_good_then(
                &root,
                "not_an_image",
                "3.png",
                b"this is a text file\n".to_vec(),
            ),
            vec!["3.png", "signature"],
        ),
        (
            "jpeg_truncated",
            jpeg_dir("jpeg_truncated", jpeg[..jpeg.len() * 2 / 3].to_vec()),
            vec!["3.jpg", "Not enough bytes|truncated"],
        ),
        (
            // Cut inside the entropy-coded scan, a few bytes before the end: the decoder
            // fills the rest in; the missing end marker gives it away.
            "jpeg_cut_in_scan",
            jpeg_dir("jpeg_cut_in_scan", jpeg[..jpeg.len() - 24].to_vec()),
            vec!["3.jpg", "Not enough bytes|FF D9"],
        ),
        (
            "jpeg_no_eoi",
            jpeg_dir("jpeg_no_eoi", jpeg[..jpeg.len() - 2].to_vec()),
            vec!["3.jpg", "FF D9"],
        ),
        (
            "empty_folder",
            folder(&root, "empty_folder", &[]),
            vec!["empty_folder", "no image files"],
        ),
        (
            "only_hidden_and_text",
            folder(
                &root,
                "only_hidden_and_text",
                &[(".1.png", good.clone()), ("notes.txt", b"x".to_vec())],
            ),
            vec!["only_hidden_and_text", "no image files"],
        ),
    ];
    let mut files: Vec<(&str, &str, Vec<u8>, Vec<&str>)> = vec![
        (
            "y4m_bad_signature",
            "y4m_bad_signature.y4m",
            b"YUV4MPEG3 W4 H4 F25:1\nFRAME\n".to_vec(),
            vec!["y4m_bad_signature.y4m", "YUV4MPEG2"],
        ),
        (
            "y4m_bad_width",
            "y4m_bad_width.y4m",
            b"YUV4MPEG2 Wx H4 F25:1\n".to_vec(),
            vec!["y4m_bad_width.y4m"],
        ),
        (
            "y4m_zero_rate",
            "y4m_zero_rate.y4m",
            b"YUV4MPEG2 W4 H4 F0:1\nFRAME\n".to_vec(),
            vec!["y4m_zero_rate.y4m"],
        ),
        (
            "y4m_zero_size",
            "y4m_zero_size.y4m",
            b"YUV4MPEG2 W0 H4 F25:1\n".to_vec(),
            vec!["y4m_zero_size.y4m", "0x4"],
        ),
        (
            "y4m_size_bomb",
            "y4m_size_bomb.y4m",
            b"YUV4MPEG2 W99999999 H99999999 F25:1\nFRAME\n".to_vec(),
            vec!["y4m_size_bomb.y4m", "over the limit"],
        ),
        (
            "y4m_no_frames",
            "y4m_no_frames.y4m",
            y4m_header(8, 6),
            vec!["y4m_no_frames.y4m", "no frames"],
        ),
        (
            "y4m_truncated_frame",
            "y4m_truncated_frame.y4m",
            {
                let mut v = y4m(8, 6, 3);
                v.truncate(v.len() - 40);
                v
            },
            vec!["y4m_truncated_frame.y4m", "frame 2"],
        ),
        (
            "y4m_zero_bytes",
            "y4m_zero_bytes.y4m",
            Vec::new(),
            vec!["y4m_zero_bytes.y4m"],
        ),
    ];
    let mut all = cases;
    for (case, file, bytes, want) in files.drain(..) {
        let p = root.join(file);
        std::fs::write(&p, bytes).unwrap();
        all.push((case, p, want));
    }
    let mut failures = Vec::new();
    for (case, input, want) in &all {
        let out_name = format!("out_{case}");
        let o = interp(input, &root.join(&out_name), &[]);
        let e = stderr(&o);
        let mut why = Vec::new();
        if o.status.code() != Some(1) {
            why.push(format!("exit {:?}", o.status.code()));
        }
        if !e.starts_with("error: ") || e.contains("panicked") {
            why.push("not one error message".into());
        }
        for w in want {
            if !w.split('|').any(|alt| e.contains(alt)) {
                why.push(format!("message lacks `{w}`"));
            }
        }
        let left = leftovers(&root, &out_name);
        if !left.is_empty() {
            why.push(format!("left behind: {left:?}"));
        }
        println!("{case}: exit {:?}: {}", o.status.code(), e.trim_end());
        if !why.is_empty() {
            failures.push(format!("{case}: {} ({})", why.join(", "), e.trim_end()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn awkward_but_valid_inputs_give_complete_outputs() {
    let root = scratch("awkward_inputs");
    let three = |name: &str, f: &dyn Fn(u64) -> Vec<u8>, ext: &str| {
        let files: Vec<(String, Vec<u8>)> = (1..=3).map(|i| (format!("{i}.{ext}"), f(i))).collect();
        let refs: Vec<(&str, Vec<u8>)> =
            files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
        folder(&root, name, &refs)
    };
    let enc = |img: image::DynamicImage| {
        let mut v = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut v), image::ImageFormat::Png)
            .unwrap();
        v
    };
    let cases: Vec<(&str, PathBuf, (u32, u32))> = vec![
        (
            "one_pixel",
            three("one_pixel", &|i| png_bytes(&rgb(1, 1, i)), "png"),
            (1, 1),
        ),
        (
            "odd_size",
            three("odd_size", &|i| png_bytes(&rgb(7, 5, i)), "png"),
            (7, 5),
        ),
        (
            "one_row",
            three("one_row", &|i| png_bytes(&rgb(9, 1, i)), "png"),
            (9, 1),
        ),
        (
            "gray",
            three(
                "gray",
                &|i| enc(image::DynamicImage::ImageRgb8(rgb(12, 10, i)).grayscale()),
                "png",
            ),
            (12, 10),
        ),
        (
            "rgba",
            three(
                "rgba",
                &|i| {
                    enc(image::DynamicImage::ImageRgb8(rgb(12, 10, i))
                        .to_rgba8()
                        .into())
                },
                "png",
            ),
            (12, 10),
        ),
        (
            "sixteen_bit",
            three(
                "sixteen_bit",
                &|i| {
                    enc(image::DynamicImage::ImageRgb8(rgb(12, 10, i))
                        .to_rgb16()
                        .into())
                },
                "png",
            ),
            (12, 10),
        ),
        (
            "jpeg",
            three("jpeg", &|i| jpeg_bytes(&rgb(16, 8, i)), "jpg"),
            (16, 8),
        ),
    ];
    let y4m_in = root.join("odd.y4m");
    std::fs::write(&y4m_in, y4m(5, 3, 3)).unwrap();
    let mut all = cases;
    all.push(("y4m_odd", y4m_in, (5, 3)));
    for (case, input, (w, h)) in &all {
        let out_name = format!("out_{case}");
        let out = root.join(&out_name);
        let o = interp(input, &out, &[]);
        assert!(o.status.success(), "{case}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{case}");
        // 3 frames at factor 2: 5 outputs, all complete, and no temporary sibling.
        assert_eq!(complete_pngs(&out, *w, *h), 5, "{case}");
        assert_eq!(leftovers(&root, &out_name), [out_name.clone()], "{case}");
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn output_folders_are_all_or_nothing() {
    let root = scratch("output_folders");
    let good = folder(
        &root,
        "good",
        &[
            ("1.png", png_bytes(&rgb(8, 6, 1))),
            ("2.png", png_bytes(&rgb(8, 6, 2))),
            ("3.png", png_bytes(&rgb(8, 6, 3))),
        ],
    );
    let bad = two_good_then(&root, "bad", "3.png", b"not a png".to_vec());
    let out = root.join("out");

    // A failed run into a new folder leaves nothing (the frames before the error included).
    let o = interp(&bad, &out, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(leftovers(&root, "out").is_empty());

    // A successful run makes the folder; a second one is refused while it holds files.
    let o = interp(&good, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(complete_pngs(&out, 8, 6), 5);
    std::fs::write(out.join("mine.txt"), b"keep").unwrap();
    let o = interp(&good, &out, &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("not empty") && stderr(&o).contains("--overwrite"),
        "{}",
        stderr(&o)
    );
    assert!(out.join("mine.txt").exists());

    // --overwrite: a failed run keeps the old folder as it was, a good one replaces it.
    let o = interp(&bad, &out, &["--overwrite"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(out.join("mine.txt").exists());
    assert_eq!(leftovers(&root, "out"), ["out"]);
    let o = interp(&good, &out, &["--overwrite"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!out.join("mine.txt").exists());
    assert_eq!(complete_pngs(&out, 8, 6), 5);
    assert_eq!(leftovers(&root, "out"), ["out"]);

    // A folder that holds the input is never replaced.
    let o = interp(&good, &root, &["--overwrite"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("delete the input"), "{}", stderr(&o));
    assert!(good.join("1.png").exists());

    // An empty existing folder is fine without --overwrite.
    let empty = root.join("empty_out");
    std::fs::create_dir(&empty).unwrap();
    let o = interp(&good, &empty, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(complete_pngs(&empty, 8, 6), 5);

    // Segments add their frames to one folder: together the whole run's names.
    let seg = root.join("seg");
    for (start, frames) in [("0", "1"), ("1", "1"), ("2", "1")] {
        let o = interp(
            &good,
            &seg,
            &["--dedup", "off", "--start", start, "--frames", frames],
        );
        assert!(o.status.success(), "{}", stderr(&o));
    }
    assert_eq!(png_names(&seg), png_names(&out));
    // A failing segment adds nothing.
    let before = png_names(&seg);
    let o = interp(
        &bad,
        &seg,
        &["--dedup", "off", "--start", "1", "--frames", "2"],
    );
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(png_names(&seg), before);
    assert_eq!(leftovers(&root, "seg"), ["seg"]);

    // A temporary folder left by a killed run (its process gone) is removed by the next run.
    let stale = root.join(".fresh.partial-999999999");
    std::fs::create_dir(&stale).unwrap();
    std::fs::File::create(stale.join("000001.png"))
        .unwrap()
        .write_all(b"half")
        .unwrap();
    let o = interp(&good, &root.join("fresh"), &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(leftovers(&root, "fresh"), ["fresh"]);
    let _ = std::fs::remove_dir_all(&root);
}

/// Files in the temporary sibling folder of the output folder `out` (0 while there is none).
fn partial_files(out: &Path) -> usize {
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    let parent = out.parent().unwrap();
    std::fs::read_dir(parent)
        .unwrap()
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(&format!(".{name}.partial-"))
        })
        .map(|e| {
            std::fs::read_dir(e.path())
                .map(|rd| rd.count())
                .unwrap_or(0)
        })
        .sum()
}

#[test]
fn sigkill_leaves_only_a_temporary_that_the_next_run_removes() {
    let root = scratch("sigkill");
    let input = root.join("in.y4m");
    std::fs::write(&input, y4m(32, 24, 4)).unwrap();
    for out_name in ["frames", "video.y4m"] {
        let out = root.join(out_name);
        // Frames on stdin, which then stays open: the run waits, mid-way, when it is killed.
        let mut child = Command::new(BIN)
            .args(["interp", "-q", "--method", "blend", "-i", "-", "-o"])
            .arg(&out)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut stdin = child.stdin.take().unwrap();
        stdin.write_all(&y4m(32, 24, 4)).unwrap();
        stdin.flush().unwrap();
        let start = std::time::Instant::now();
        let temp_y4m = root.join(".video.partial.y4m");
        loop {
            let written = if out_name == "frames" {
                partial_files(&out) >= 3
            } else {
                // (buffered: the file exists from the start, its bytes come in 1 MiB blocks)
                temp_y4m.exists()
            };
            if written {
                break;
            }
            assert!(
                start.elapsed().as_secs() < 60,
                "{out_name}: nothing written"
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        child.kill().unwrap(); // SIGKILL: no handler, no destructor runs
        child.wait().unwrap();
        drop(stdin);
        assert!(!out.exists(), "{out_name}: visible under the output name");
        assert_eq!(
            leftovers(&root, out_name).len(),
            1,
            "{out_name}: one temporary"
        );
        // The next run to the same output removes (folder) or reuses (file) the temporary.
        let o = interp(&input, &out, &[]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(leftovers(&root, out_name), [out_name], "{out_name}");
    }
    assert_eq!(complete_pngs(&root.join("frames"), 32, 24), 7);
    let _ = std::fs::remove_dir_all(&root);
}
