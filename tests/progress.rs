//! Progress on long runs: the stress suite and `render` report cases, rays and rows as they go,
//! on standard error, without changing their results or their standard output.

use std::process::Command;

use microwalk::embree::Device;
use microwalk::lab::progress::Step;
use microwalk::lab::{bench, metrics, render, scenes, stress};

/// The suite reports each case as it starts, the rays it has shot as it goes, and a line when
/// it is done, in order; the rays it last reports are the case's own.
#[test]
fn run_reports_cases_and_rays_as_it_goes() {
    use microwalk::lab::progress::Event;
    let config = stress::Config {
        rays: 3000,
        seed: 5,
        only: vec!["sphere-inside".into(), "occluded".into()],
    };
    let mut events = Vec::new();
    let report = stress::run_with_progress(&config, &mut |e| events.push(e)).unwrap();
    assert_eq!(report.cases.len(), 2);
    let finished: Vec<(usize, usize, String)> = events
        .iter()
        .filter_map(|e| match e {
            Event::Finished { index, total, line } => Some((*index, *total, line.clone())),
            Event::Started { .. } => None,
        })
        .collect();
    assert_eq!(finished.len(), 2, "{events:?}");
    for (k, case) in report.cases.iter().enumerate() {
        let (index, total, line) = &finished[k];
        assert_eq!((*index, *total), (k, 2));
        assert!(
            line.starts_with(&format!("{}: {} rays, 0 leaks", case.name, case.rays)),
            "{line}"
        );
        // The last word on the case before it finished: every ray it shot.
        let at = events
            .iter()
            .position(|e| matches!(e, Event::Finished { index, .. } if *index == k))
            .unwrap();
        let Event::Started { index, what, .. } = &events[at - 1] else {
            panic!("{events:?}")
        };
        assert_eq!(*index, k);
        assert_eq!(what, &format!("{}: {} rays", case.name, case.rays));
    }
}

/// Each pass of a render reports its rows in order up to the image's height; traced band by
/// band, the hits are those of all the rays traced at once.
#[test]
fn render_reports_rows_of_each_pass_and_traces_every_ray() {
    let device = Device::new().unwrap();
    let spec = scenes::builtin("triangle").unwrap();
    let built = bench::build(&device, &spec, bench::Method::Walk, 16, 1 << 30).unwrap();
    let (w, h) = (40, 130);
    let mut steps: Vec<(String, u64, u64)> = Vec::new();
    let mut progress = |s: Step| steps.push((s.stage.to_string(), s.done, s.total));
    let g = &render::Geometric;
    let frame = render::render(&built.scene, &spec.camera, w, h, 1e-4, g, &mut progress);
    assert_eq!(frame.rays.len(), (w * h) as usize);
    assert_eq!(frame.hits, metrics::trace(&built.scene, &frame.rays).0);
    assert!(frame.hits.iter().flatten().count() > 500);
    assert_eq!(frame.image.rgb.len(), 3 * frame.rays.len());
    let stages = ["primary rays", "shading normals", "shadow rays"];
    for stage in stages {
        let done: Vec<u64> = steps
            .iter()
            .filter(|s| s.0 == stage)
            .map(|s| {
                assert_eq!(s.2, h as u64, "{s:?}");
                s.1
            })
            .collect();
        // 130 rows in bands of 3: 43 bands and one of a row.
        assert_eq!(done.len(), 44, "{stage}: {done:?}");
        assert!(done.windows(2).all(|p| p[0] < p[1]), "{stage}: {done:?}");
        assert_eq!(done.last(), Some(&(h as u64)));
    }
    assert_eq!(steps.len(), 3 * 44, "{steps:?}");
}

/// `render` outside a terminal: a line per stage on standard error, the figures alone on
/// standard output.
#[test]
fn cli_render_logs_its_stages_to_standard_error() {
    let out_png = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("progress-render.png");
    let out = Command::new(env!("CARGO_BIN_EXE_microwalk"))
        .args([
            "render", "--scene", "triangle", "--n", "8", "--size", "48x32",
        ])
        .arg("--out")
        .arg(&out_png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let log = String::from_utf8_lossy(&out.stderr);
    let stages: Vec<&str> = log
        .lines()
        .map(|l| {
            let l = l
                .strip_prefix("render: ")
                .unwrap_or_else(|| panic!("{log}"));
            l.split(" done in ").next().unwrap()
        })
        .collect();
    assert_eq!(stages.len(), 4, "{log}");
    assert!(stages[0].starts_with("walk built in "), "{log}");
    assert_eq!(
        stages[1..],
        ["primary rays", "shading normals", "shadow rays"]
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(stdout.lines().count(), 1, "{stdout}");
    assert!(
        stdout.starts_with("triangle walk N = 8: build "),
        "{stdout}"
    );
    assert!(out_png.exists());
}
