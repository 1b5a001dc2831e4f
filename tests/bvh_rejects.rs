//! Every way the parser must reject a file, each with its stable code and
//! the line (and column where it pins down the token) of the offence; the
//! limits; a huge `Frames:` that must fail without allocating; and the
//! tolerances that rejecting must not cost.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use motiondb::core::bvh::{Limit, ParseError, ParseErrorKind, ParseLimits, parse};

/// Records the largest single allocation made by the current thread, so a
/// test can show that parsing did not reserve memory for a declared size.
struct Tracking;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.with(|c| c.set(c.get().max(layout.size())));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.with(|c| c.set(c.get().max(new_size)));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Tracking = Tracking;

/// A valid file; the line numbers in the tests refer to it:
/// 1 HIERARCHY, 2 ROOT, 6 JOINT Spine, 9 Spine's CHANNELS, 10 End Site,
/// 16 MOTION, 17 Frames, 18 Frame Time, 19-20 the frames.
const BASE: &str = "HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.033333
0 0 0 0 0 0 0 0 0
1 2 3 4 5 6 7 8 9
";

fn lines() -> Vec<String> {
    BASE.lines().map(str::to_owned).collect()
}

/// BASE with line `n` (1-based) replaced.
fn with_line(n: usize, text: &str) -> String {
    let mut l = lines();
    l[n - 1] = text.to_owned();
    l.join("\n") + "\n"
}

/// BASE without line `n`.
fn without_line(n: usize) -> String {
    let mut l = lines();
    l.remove(n - 1);
    l.join("\n") + "\n"
}

/// The first `n` lines of BASE, each with its newline.
fn first_lines(n: usize) -> String {
    lines()[..n].iter().map(|l| format!("{l}\n")).collect()
}

fn reject_with(input: &[u8], limits: &ParseLimits) -> ParseError {
    match parse(input, limits) {
        Ok(clip) => panic!(
            "accepted a file that must be rejected: {} frames",
            clip.frames
        ),
        Err(e) => e,
    }
}

fn reject(input: &str) -> ParseError {
    reject_with(input.as_bytes(), &ParseLimits::default())
}

#[track_caller]
fn assert_at(e: &ParseError, code: &str, line: usize, column: Option<usize>) {
    assert_eq!(e.code(), code, "{e}");
    assert_eq!(e.line, line, "{e}");
    if let Some(c) = column {
        assert_eq!(e.column, c, "{e}");
    }
}

#[test]
fn the_base_file_parses() {
    let clip = parse(BASE.as_bytes(), &ParseLimits::default()).unwrap();
    assert_eq!(clip.frames, 2);
    assert_eq!(clip.skeleton.channel_count, 9);
    assert_eq!(
        clip.frame(1),
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    );
}

#[test]
fn empty_or_blank_input_is_rejected_as_empty() {
    for input in ["", " \n\t\r\n  ", "\u{feff}"] {
        assert_at(&reject(input), "empty_input", 1, Some(1));
    }
}

#[test]
fn binary_bytes_are_rejected_as_not_text() {
    let png = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR";
    assert_at(
        &reject_with(png, &ParseLimits::default()),
        "not_text",
        1,
        Some(1),
    );

    // Invalid UTF-8 inside a joint name on line 6: "\tJOINT Sp" is 9 bytes.
    let mut bytes = BASE.as_bytes().to_vec();
    let at = BASE.find("Spine").unwrap() + 2;
    bytes[at] = 0xff;
    assert_at(
        &reject_with(&bytes, &ParseLimits::default()),
        "not_text",
        6,
        Some(10),
    );

    // A NUL byte in the motion: "1 2 " is 4 bytes of line 20.
    let nul = BASE.replace("1 2 3", "1 2 \0");
    assert_at(&reject(&nul), "not_text", 20, Some(5));

    // A control byte in the hierarchy.
    let bell = with_line(8, "\t\tOFFSET 0 \x07 0");
    assert_at(&reject(&bell), "not_text", 8, Some(12));
}

#[test]
fn a_file_not_starting_with_hierarchy_is_rejected() {
    assert_at(&reject(&without_line(1)), "missing_hierarchy", 1, Some(1));
    assert_at(
        &reject("\n\n  hello world\n"),
        "missing_hierarchy",
        3,
        Some(3),
    );
}

#[test]
fn a_hierarchy_cut_short_is_rejected_as_truncated() {
    // Cut after Spine's CHANNELS line: the input ends at line 10, column 1.
    let e = reject(&first_lines(9));
    assert_at(&e, "truncated_hierarchy", 10, Some(1));
    assert_eq!(e.joint.as_deref(), Some("Spine"));
    assert_at(&reject("HIERARCHY\n"), "truncated_hierarchy", 2, Some(1));
    // Cut inside OFFSET's numbers, no final newline.
    assert_at(
        &reject(BASE.split("0 10").next().unwrap()),
        "truncated_hierarchy",
        8,
        Some(10),
    );
}

#[test]
fn a_hierarchy_without_motion_is_rejected() {
    assert_at(&reject(&first_lines(15)), "missing_motion", 16, Some(1));
    let e = reject(&with_line(16, "MOTON"));
    assert_at(&e, "unexpected_token", 16, Some(1));
    assert!(e.to_string().contains("ROOT or MOTION"), "{e}");
}

#[test]
fn a_motion_section_cut_short_is_rejected_as_truncated() {
    assert_at(&reject(&first_lines(16)), "truncated_motion", 17, Some(1));
    assert_at(&reject(&first_lines(17)), "truncated_motion", 18, Some(1));
    assert_at(
        &reject(&with_line(17, "Frame Time: 0.03")),
        "unexpected_token",
        17,
        Some(1),
    );
}

#[test]
fn unbalanced_braces_are_rejected() {
    // One '}' too many: after the ROOT closed.
    let extra = first_lines(15) + "}\n" + &lines()[15..].join("\n");
    assert_at(&reject(&extra), "unbalanced_braces", 16, Some(1));
    // One '}' too few: MOTION (now line 15) arrives with Hips still open.
    let e = reject(&without_line(14));
    assert_at(&e, "unbalanced_braces", 15, Some(1));
    assert_eq!(e.joint.as_deref(), Some("Hips"));
    // A stray '{' inside a block.
    assert_at(
        &reject(&with_line(8, "\t\t{")),
        "unbalanced_braces",
        8,
        Some(3),
    );
    // A second ROOT inside the first.
    assert_at(
        &reject(&with_line(6, "\tROOT Other")),
        "unbalanced_braces",
        6,
        Some(2),
    );
}

#[test]
fn an_unknown_channel_name_is_rejected_at_the_name() {
    // "\t\tCHANNELS 3 Zrotation " is 23 bytes.
    let e = reject(&with_line(9, "\t\tCHANNELS 3 Zrotation Xrotaton Yrotation"));
    assert_at(&e, "unknown_channel", 9, Some(24));
    assert_eq!(e.joint.as_deref(), Some("Spine"));
    assert!(e.to_string().contains("\"Xrotaton\""), "{e}");
}

#[test]
fn a_channels_count_that_does_not_match_the_names_is_rejected_at_the_count() {
    let fewer = reject(&with_line(
        9,
        "\t\tCHANNELS 4 Zrotation Xrotation Yrotation",
    ));
    assert_at(&fewer, "channel_count_mismatch", 9, Some(12));
    assert_eq!(
        fewer.kind,
        ParseErrorKind::ChannelCountMismatch {
            declared: 4,
            found: 3
        }
    );
    let more = reject(&with_line(
        9,
        "\t\tCHANNELS 2 Zrotation Xrotation Yrotation",
    ));
    assert_at(&more, "channel_count_mismatch", 9, Some(12));
    assert_eq!(
        more.kind,
        ParseErrorKind::ChannelCountMismatch {
            declared: 2,
            found: 3
        }
    );
    assert_at(
        &reject(&with_line(9, "\t\tCHANNELS three Zrotation")),
        "not_a_number",
        9,
        Some(12),
    );
}

#[test]
fn a_channel_listed_twice_is_rejected() {
    let e = reject(&with_line(
        9,
        "\t\tCHANNELS 3 Zrotation Xrotation Zrotation",
    ));
    assert_at(&e, "duplicate_channel", 9, Some(34));
}

#[test]
fn a_duplicate_joint_name_is_rejected_at_the_second_use() {
    let e = reject(&with_line(6, "\tJOINT Hips"));
    assert_at(&e, "duplicate_joint", 6, Some(8));
    assert_eq!(
        e.kind,
        ParseErrorKind::DuplicateJoint {
            name: "Hips".into(),
            first_line: 2
        }
    );
}

#[test]
fn a_block_without_offset_or_a_hierarchy_without_channels_is_rejected() {
    assert_at(&reject(&without_line(12)), "missing_offset", 12, Some(3));
    assert_at(&reject(&without_line(8)), "missing_offset", 13, Some(2));
    let no_channels = without_line(9).replace(
        "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n",
        "",
    );
    assert_at(&reject(&no_channels), "no_channels", 14, Some(1));
}

#[test]
fn unexpected_keywords_inside_blocks_are_rejected() {
    assert_at(
        &reject(&with_line(8, "\t\tOFSET 0 10 0")),
        "unexpected_token",
        8,
        Some(3),
    );
    assert_at(
        &reject(&with_line(12, "\t\t\tJOINT Tip")),
        "unexpected_token",
        12,
        Some(4),
    );
    assert_at(
        &reject(&with_line(10, "\t\tEnd Sight")),
        "unexpected_token",
        10,
        Some(7),
    );
    assert_at(
        &reject(&with_line(6, "\tJOINT")),
        "unexpected_token",
        7,
        Some(2),
    );
}

#[test]
fn a_frame_line_with_the_wrong_number_of_values_is_rejected() {
    // Too few: reported where the next value was expected, at the line's end.
    let e = reject(&with_line(20, "1 2 3 4 5 6 7 8"));
    assert_at(&e, "wrong_value_count", 20, Some(16));
    assert_eq!(
        e.kind,
        ParseErrorKind::WrongValueCount {
            expected: 9,
            found: 8
        }
    );
    // Too many: reported at the first value too many.
    let e = reject(&with_line(20, "1 2 3 4 5 6 7 8 9 10 11"));
    assert_at(&e, "wrong_value_count", 20, Some(19));
    assert_eq!(
        e.kind,
        ParseErrorKind::WrongValueCount {
            expected: 9,
            found: 11
        }
    );
}

#[test]
fn fewer_frame_lines_than_declared_are_rejected_at_the_end() {
    let e = reject(&with_line(17, "Frames: 3"));
    assert_at(&e, "too_few_frames", 21, Some(1));
    assert_eq!(
        e.kind,
        ParseErrorKind::TooFewFrames {
            declared: 3,
            found: 2
        }
    );
}

#[test]
fn more_frame_lines_than_declared_are_rejected_at_the_first_extra() {
    assert_at(
        &reject(&with_line(17, "Frames: 1")),
        "too_many_frames",
        20,
        Some(1),
    );
}

#[test]
fn a_value_that_is_not_a_number_is_rejected_with_its_joint() {
    let e = reject(&with_line(20, "1 2 x 4 5 6 7 8 9"));
    assert_at(&e, "not_a_number", 20, Some(5));
    assert_eq!(e.joint.as_deref(), Some("Hips"));
    let e = reject(&with_line(20, "1 2 3 4 5 6 7 8abc 9"));
    assert_at(&e, "not_a_number", 20, Some(15));
    assert_eq!(e.joint.as_deref(), Some("Spine"));
    assert_at(
        &reject(&with_line(20, "1 2 3 4 5 6 7 8 9,")),
        "not_a_number",
        20,
        Some(17),
    );
    assert_at(
        &reject(&with_line(8, "\t\tOFFSET 0 ten 0")),
        "not_a_number",
        8,
        Some(12),
    );
}

#[test]
fn a_value_that_is_not_finite_is_rejected() {
    for bad in ["inf", "-Infinity", "NaN", "1e39"] {
        let e = reject(&with_line(20, &format!("1 2 3 {bad} 5 6 7 8 9")));
        assert_at(&e, "not_finite", 20, Some(7));
    }
    assert_at(
        &reject(&with_line(8, "\t\tOFFSET 0 nan 0")),
        "not_finite",
        8,
        Some(12),
    );
    assert_at(
        &reject(&with_line(8, "\t\tOFFSET 0 1e999 0")),
        "not_finite",
        8,
        Some(12),
    );
}

#[test]
fn a_frame_time_that_is_not_positive_and_finite_is_rejected() {
    for bad in ["0", "-0.033", "abc", "inf", "nan", "0.0"] {
        let e = reject(&with_line(18, &format!("Frame Time: {bad}")));
        assert_at(&e, "bad_frame_time", 18, Some(13));
    }
}

#[test]
fn zero_or_malformed_frame_counts_are_rejected() {
    assert_at(
        &reject(&with_line(17, "Frames: 0")),
        "zero_frames",
        17,
        Some(9),
    );
    for bad in ["-2", "2.5", "two"] {
        assert_at(
            &reject(&with_line(17, &format!("Frames: {bad}"))),
            "bad_frame_count",
            17,
            Some(9),
        );
    }
}

#[test]
fn a_huge_frame_count_fails_fast_without_allocating_for_it() {
    let huge = with_line(17, "Frames: 1000000000000");
    let e = reject(&huge);
    assert_at(&e, "limit_exceeded", 17, Some(9));
    assert_eq!(
        e.kind,
        ParseErrorKind::LimitExceeded {
            limit: Limit::Frames,
            max: 1_000_000
        }
    );

    // With every limit lifted the parser must still not reserve 9e12 floats:
    // it fails once the two frames present run out.
    let unlimited = ParseLimits {
        max_depth: usize::MAX,
        max_joints: usize::MAX,
        max_channels: usize::MAX,
        max_frames: usize::MAX,
        max_values: usize::MAX,
        max_name_len: usize::MAX,
    };
    LARGEST.with(|c| c.set(0));
    let start = std::time::Instant::now();
    let e = reject_with(huge.as_bytes(), &unlimited);
    let largest = LARGEST.with(Cell::get);
    assert_eq!(
        e.kind,
        ParseErrorKind::TooFewFrames {
            declared: 1_000_000_000_000,
            found: 2
        }
    );
    assert!(largest < 64 * 1024, "largest allocation {largest} bytes");
    assert!(start.elapsed().as_secs_f64() < 1.0);

    let e = reject_with(
        with_line(17, "Frames: 123456789012345678901234567890").as_bytes(),
        &unlimited,
    );
    assert_at(&e, "limit_exceeded", 17, Some(9));
}

fn limits(f: impl FnOnce(&mut ParseLimits)) -> ParseLimits {
    let mut l = ParseLimits::default();
    f(&mut l);
    l
}

#[track_caller]
fn assert_limit(l: ParseLimits, limit: Limit, line: usize, column: usize) {
    let e = reject_with(BASE.as_bytes(), &l);
    assert_at(&e, "limit_exceeded", line, Some(column));
    match e.kind {
        ParseErrorKind::LimitExceeded { limit: got, .. } => assert_eq!(got, limit),
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().contains(limit.field()), "{e}");
}

#[test]
fn each_limit_rejects_a_file_that_goes_past_it() {
    // Hips (1) > Spine (2) > End Site (3).
    assert_limit(limits(|l| l.max_depth = 2), Limit::Depth, 10, 3);
    assert!(parse(BASE.as_bytes(), &limits(|l| l.max_depth = 3)).is_ok());
    assert_limit(limits(|l| l.max_joints = 1), Limit::Joints, 6, 2);
    assert_limit(limits(|l| l.max_channels = 8), Limit::Channels, 9, 12);
    assert_limit(limits(|l| l.max_frames = 1), Limit::Frames, 17, 9);
    assert_limit(limits(|l| l.max_values = 17), Limit::Values, 17, 9);
    assert_limit(limits(|l| l.max_name_len = 3), Limit::NameLength, 2, 6);
    assert!(
        parse(
            BASE.as_bytes(),
            &limits(|l| {
                l.max_joints = 2;
                l.max_channels = 9;
                l.max_frames = 2;
                l.max_values = 18;
                l.max_name_len = 5;
            })
        )
        .is_ok()
    );
}

#[test]
fn a_deeply_nested_file_is_rejected_by_the_depth_limit_without_recursion() {
    let depth = 100_000;
    let mut text = String::from("HIERARCHY\n");
    for i in 0..depth {
        text.push_str(&format!(
            "{} J{i}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Xrotation\n",
            if i == 0 { "ROOT" } else { "JOINT" }
        ));
    }
    let e = reject(&text);
    assert_eq!(e.code(), "limit_exceeded");
    // With the limit lifted the input simply ends inside the blocks.
    let e = reject_with(
        text.as_bytes(),
        &limits(|l| {
            l.max_depth = usize::MAX;
            l.max_joints = usize::MAX;
            l.max_channels = usize::MAX;
        }),
    );
    assert_eq!(e.code(), "truncated_hierarchy");
}

#[test]
fn messages_say_where_what_was_expected_and_what_was_found() {
    let e = reject(&with_line(20, "1 2 x 4 5 6 7 8 9"));
    let text = e.to_string();
    assert!(
        text.starts_with("line 20, column 5 (joint \"Hips\"):"),
        "{text}"
    );
    assert!(text.contains("expected a number, found \"x\""), "{text}");
    assert!(text.ends_with("[not_a_number]"), "{text}");
    let boxed: Box<dyn std::error::Error> = Box::new(e);
    assert!(!boxed.to_string().is_empty());
}

// The tolerances real files need; rejecting must not cost any of them.

#[test]
fn crlf_tabs_blank_lines_trailing_blanks_and_a_bom_are_accepted() {
    let messy = format!(
        "\u{feff}{}",
        BASE.replace('\n', "  \r\n\r\n")
            .replace('\t', "    ")
            .replace("0 0 0 0 0 0 0 0 0", "0\t0  0 0 0 0 0 0 0\t")
    );
    let clip = parse(messy.as_bytes(), &ParseLimits::default()).unwrap();
    let base = parse(BASE.as_bytes(), &ParseLimits::default()).unwrap();
    assert_eq!(clip, base);
}

#[test]
fn frame_lines_read_by_the_fast_path_or_the_general_one_give_the_same_values() {
    // Most lines plain, some with a value only the general loop reads
    // (exponents, a plus sign, 25 digits, tabs, CRLF, a blank line before):
    // every value as std's parser reads its token, lines in any mix.
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut frames = String::new();
    let mut want: Vec<f32> = Vec::new();
    let n_frames = 300;
    for _ in 0..n_frames {
        let odd = next() % 4 == 0;
        let mut line = Vec::new();
        for c in 0..9 {
            let r = next();
            let v = (r % 2_000_000) as f64 / 10f64.powi((r >> 24) as i32 % 7) - 100.0;
            let token = match (odd && c == (r >> 40) as usize % 9, (r >> 50) % 4) {
                (true, 0) => format!("{v:e}"),
                (true, 1) => format!("+{}", v.abs()),
                (true, 2) => format!("{:.25}", v.abs() / 1e3),
                _ => format!("{v:.6}"),
            };
            want.push(token.parse().unwrap());
            line.push(token);
        }
        let sep = if odd && next() % 2 == 0 { "\t" } else { " " };
        let end = if odd && next() % 2 == 0 {
            " \r\n"
        } else {
            "\n"
        };
        if odd && next() % 3 == 0 {
            frames.push_str("  \n");
        }
        frames.push_str(&line.join(sep));
        frames.push_str(end);
    }
    let text = BASE
        .replace("Frames: 2", &format!("Frames: {n_frames}"))
        .replace("0 0 0 0 0 0 0 0 0\n1 2 3 4 5 6 7 8 9\n", &frames);
    let clip = parse(text.as_bytes(), &ParseLimits::default()).unwrap();
    assert_eq!(clip.frames, n_frames);
    let got: Vec<u32> = clip.motion.iter().map(|v| v.to_bits()).collect();
    let want: Vec<u32> = want.iter().map(|v| v.to_bits()).collect();
    assert_eq!(got, want);
}

#[test]
fn no_final_newline_exponents_and_a_bare_fraction_frame_time_are_accepted() {
    let text = BASE
        .trim_end()
        .replace("Frame Time: 0.033333", "Frame Time: .0083333")
        .replace("1 2 3", "1.5e-007 -2E+02 3.");
    let clip = parse(text.as_bytes(), &ParseLimits::default()).unwrap();
    assert_eq!(clip.frame_time, 0.0083333);
    assert_eq!(&clip.frame(1)[..3], &[1.5e-7, -200.0, 3.0]);
}

#[test]
fn joint_names_with_colons_and_spaces_and_glued_braces_are_accepted() {
    let text = BASE
        .replace("ROOT Hips", "ROOT mixamorig:Hips")
        .replace("JOINT Spine\n\t{", "JOINT Left Spine.001 {");
    let clip = parse(text.as_bytes(), &ParseLimits::default()).unwrap();
    assert_eq!(clip.skeleton.joints[0].name, "mixamorig:Hips");
    assert_eq!(clip.skeleton.joints[1].name, "Left Spine.001");
}

#[test]
fn several_roots_and_mixed_rotation_orders_are_accepted() {
    let second = "ROOT Prop\n{\n\tOFFSET 1 2 3\n\tCHANNELS 4 Xposition Yrotation Xrotation Zrotation\n\tEnd Site\n\t{\n\t\tOFFSET 0 1 0\n\t}\n}\n";
    let text = BASE
        .replace("MOTION", &format!("{second}MOTION"))
        .replace("0 0 0 0 0 0 0 0 0", "0 0 0 0 0 0 0 0 0 10 11 12 13")
        .replace("1 2 3 4 5 6 7 8 9", "1 2 3 4 5 6 7 8 9 14 15 16 17");
    let clip = parse(text.as_bytes(), &ParseLimits::default()).unwrap();
    let prop = &clip.skeleton.joints[2];
    assert_eq!(prop.parent, None);
    assert_eq!(prop.channel_start, 9);
    assert_eq!(prop.end_sites, vec![[0.0, 1.0, 0.0]]);
    assert_eq!(clip.skeleton.channel_count, 13);
    assert_eq!(clip.frame(1)[12], 17.0);
}
