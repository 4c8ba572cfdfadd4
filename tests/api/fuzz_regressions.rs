//! What fuzzing found (issue 22; `bash tools/fuzz.sh TARGET SECONDS`, targets in fuzz/), one test
//! per finding, named after it, with the input that found it: each must now be a typed error
//! (or a clean read), never a panic. Plus the seed corpus of every target read through the same
//! calls the fuzz targets make, so a parser change that panics on a seed fails here, in
//! `cargo test`, without the fuzzing tools.

use std::path::{Path, PathBuf};

use brushflow::flow::FlowField;
use brushflow::frame::Rational;
use brushflow::io::images::ImageSequence;
use brushflow::io::v4l2::CaptureOptions;
use brushflow::io::y4m::Y4mSource;
use brushflow::io::{Limits, SourceOptions};
use brushflow::synth::Ablate;

/// What the `y4m` fuzz target does with its bytes: read the stream to its end.
fn read_y4m(data: &[u8]) -> brushflow::Result<usize> {
    let reader = Box::new(std::io::Cursor::new(data.to_vec()));
    let source = Y4mSource::from_reader(reader, "fuzz", &SourceOptions::default())?;
    let mut n = 0;
    for f in source.take(64) {
        f?;
        n += 1;
    }
    Ok(n)
}

/// What the `images` fuzz target does: `data` as the files of a folder, read to the end.
fn read_images(data: &[u8], dir: &Path) -> brushflow::Result<usize> {
    let exts = brushflow::io::images::IMAGE_EXTENSIONS;
    let (&pick, rest) = data.split_first().expect("a byte");
    let ext = exts[pick as usize % exts.len()];
    let (a, b) = match rest.windows(4).position(|w| w == b"NEXT") {
        Some(i) => (&rest[..i], &rest[i + 4..]),
        None => (rest, rest),
    };
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(format!("1.{ext}")), a).unwrap();
    std::fs::write(dir.join(format!("2.{ext}")), b).unwrap();
    let opts = SourceOptions {
        limits: Limits {
            max_width: 4096,
            max_height: 4096,
            max_pixels: 1 << 22,
            ..Limits::default()
        },
        warnings: false,
        ..SourceOptions::default()
    };
    let source = ImageSequence::open(dir, &opts)?;
    let mut n = 0;
    for f in source {
        f?;
        n += 1;
    }
    Ok(n)
}

/// What the `cli` fuzz target does with its text.
fn parse_cli(s: &str) {
    let (a, b) = s.split_once('\n').unwrap_or((s, s));
    if let (Some(r), Some(q)) = (Rational::parse(a), Rational::parse(b)) {
        let _ = format!("{r}");
        let _ = (r.to_f64(), r.cmp(&q), r.recip(), r.floor(), r.ceil());
        let _ = (
            r.checked_add(q),
            r.checked_sub(q),
            r.checked_mul(q),
            r.checked_div(q),
        );
    }
    let _ = CaptureOptions::parse(Some(a), Some(b));
    let _ = Ablate::parse(s);
    let _ = brushflow::MethodKind::parse(s);
    let _ = brushflow::gpu::Backend::parse(s);
}

fn corpus(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target);
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    assert!(!v.is_empty(), "{}: no seeds", dir.display());
    v
}

#[test]
fn every_committed_fuzz_seed_reads_without_panicking() {
    for p in corpus("y4m") {
        let _ = read_y4m(&std::fs::read(&p).unwrap());
    }
    let dir = std::env::temp_dir().join(format!("bf_fuzz_seeds_{}", std::process::id()));
    for p in corpus("images") {
        let _ = read_images(&std::fs::read(&p).unwrap(), &dir);
    }
    let _ = std::fs::remove_dir_all(&dir);
    for p in corpus("flo") {
        let _ = FlowField::from_flo_bytes(&std::fs::read(&p).unwrap());
    }
    for p in corpus("cli") {
        parse_cli(&String::from_utf8_lossy(&std::fs::read(&p).unwrap()));
    }
}

/// Found by the `y4m` target at about 21 000 executions (seconds): a header token that starts
/// with a two-byte UTF-8 character (`Ш4`) was split at byte 1 to separate its one-letter tag,
/// inside the character: a panic in `str::split_at`. Now the token is an unknown tag, ignored
/// as the format asks, and the stream reads on.
#[test]
fn y4m_tag_split_inside_a_utf8_char() {
    let data = include_bytes!("../data/fuzz/y4m-tag-split-inside-a-utf8-char");
    let _ = read_y4m(data);
    // A well-formed stream with such a tag reads.
    let mut v = "YUV4MPEG2 W2 H2 F25:1 C444 \u{428}4 \u{e9}t\u{e9}\nFRAME\n"
        .as_bytes()
        .to_vec();
    v.extend_from_slice(&[128; 12]);
    assert_eq!(read_y4m(&v).unwrap(), 1);
}
