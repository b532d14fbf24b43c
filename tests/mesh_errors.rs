//! Every construction error comes back as its own readable error, never a panic.

use glam::{Vec2, Vec3};
use microwalk::Error;
use microwalk::displacement::{BasePoint, BaseTriangle, Builtin, Constant, Displacement, Sine};
use microwalk::mesh::{DisplacedMesh, MAX_N, MeshData};

fn good() -> MeshData {
    MeshData {
        positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)],
        normals: vec![Vec3::Z; 4],
        uvs: Some(vec![Vec2::ZERO, Vec2::X, Vec2::Y, Vec2::ONE]),
        triangles: vec![[0, 1, 2], [1, 3, 2]],
    }
}

struct BadBounds;
impl Displacement for BadBounds {
    fn height(&self, _: &BasePoint) -> f32 {
        0.0
    }
    fn bounds(&self, _: &BaseTriangle) -> [f32; 2] {
        [1.0, -1.0]
    }
}

fn build(data: MeshData, n: u32) -> Result<(), Error> {
    DisplacedMesh::new(data, n, Builtin::Constant(Constant(0.01))).map(|_| ())
}

#[test]
fn the_good_mesh_builds() {
    build(good(), 8).unwrap();
    build(good(), 1).unwrap();
    build(good(), MAX_N).unwrap();
}

#[test]
fn each_bad_input_is_its_own_readable_error() {
    type Case = (
        &'static str,
        Box<dyn Fn(&mut MeshData, &mut u32)>,
        &'static str,
    );
    let cases: Vec<Case> = vec![
        (
            "no vertices",
            Box::new(|m, _| *m = MeshData::default()),
            "mesh is empty: no vertices",
        ),
        (
            "no triangles",
            Box::new(|m, _| m.triangles.clear()),
            "mesh is empty: no triangles",
        ),
        (
            "N = 0",
            Box::new(|_, n| *n = 0),
            "grid resolution N = 0 is out of range",
        ),
        (
            "N too large",
            Box::new(|_, n| *n = MAX_N + 1),
            "is out of range (1 to 32768)",
        ),
        (
            "NaN position",
            Box::new(|m, _| m.positions[2].y = f32::NAN),
            "position 2 is not finite",
        ),
        (
            "infinite position",
            Box::new(|m, _| m.positions[1].x = f32::INFINITY),
            "position 1 is not finite",
        ),
        (
            "NaN normal",
            Box::new(|m, _| m.normals[3].z = f32::NAN),
            "normal 3 is not finite",
        ),
        (
            "infinite normal",
            Box::new(|m, _| m.normals[0].x = f32::NEG_INFINITY),
            "normal 0 is not finite",
        ),
        (
            "NaN uv",
            Box::new(|m, _| m.uvs.as_mut().unwrap()[1].x = f32::NAN),
            "uv 1 is not finite",
        ),
        (
            "zero normal",
            Box::new(|m, _| m.normals[2] = Vec3::ZERO),
            "vertex normal 2 has zero length",
        ),
        (
            "missing normals",
            Box::new(|m, _| m.normals.clear()),
            "normals has 0 entries but the mesh has 4 vertices",
        ),
        (
            "short uvs",
            Box::new(|m, _| m.uvs = Some(vec![Vec2::ZERO])),
            "uvs has 1 entries but the mesh has 4 vertices",
        ),
        (
            "index out of range",
            Box::new(|m, _| m.triangles[1][1] = 9),
            "triangle 1 refers to vertex 9, but the mesh has 4 vertices",
        ),
        (
            "zero-area triangle",
            Box::new(|m, _| m.triangles[0] = [0, 1, 1]),
            "triangle 0 has zero area",
        ),
        (
            "collinear triangle",
            Box::new(|m, _| m.positions[2] = Vec3::new(2.0, 0.0, 0.0)),
            "triangle 0 has zero area",
        ),
    ];
    let mut seen = std::collections::HashSet::new();
    for (name, mutate, expected) in cases {
        let (mut data, mut n) = (good(), 8);
        mutate(&mut data, &mut n);
        let err = build(data, n).expect_err(name);
        let text = err.to_string();
        assert!(
            text.contains(expected),
            "{name}: got {text:?}, expected it to contain {expected:?}"
        );
        assert!(
            seen.insert(text.clone()),
            "{name}: the same text as another case: {text}"
        );
    }
}

#[test]
fn invalid_displacement_bounds_are_an_error() {
    let err = DisplacedMesh::new(good(), 4, BadBounds)
        .map(|_| ())
        .unwrap_err();
    assert!(
        matches!(err, Error::InvalidBounds { triangle: 0, .. }),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("displacement bounds of triangle 0 are invalid")
    );
}

/// Unusual but valid input is traced, not refused: normals on both sides of the face, pointing
/// inwards, in the face's plane, and columns that cross take the general route, counted in the
/// mesh's statistics.
#[test]
fn folding_shells_are_accepted_and_counted() {
    let mesh = |normals: Vec<Vec3>, d: Builtin| {
        let mut data = good();
        data.normals = normals;
        DisplacedMesh::new(data, 8, d).expect("a folding shell is traced, not refused")
    };
    let small = || Builtin::Constant(Constant(0.01));
    let mut inwards = vec![Vec3::Z; 4];
    inwards[1] = -Vec3::Z;
    let s = mesh(inwards, small()).stats();
    assert_eq!(
        (s.triangles, s.walk, s.normals_across_face),
        (2, 0, 2),
        "{s:?}"
    );
    let mut in_face = vec![Vec3::Z; 4];
    in_face[0] = Vec3::X;
    let s = mesh(in_face, small()).stats();
    assert_eq!((s.walk, s.normals_across_face), (1, 1), "{s:?}");
    // Normals tilted 80 degrees towards each other: with heights ranging over the size of the
    // triangle the columns along the normals cross (at a height of about 0.7).
    let tilt = |x: f32, y: f32| Vec3::new(x, y, 0.18).normalize();
    let tilted = vec![
        tilt(1.0, 1.0),
        tilt(-1.0, 1.0),
        tilt(1.0, -1.0),
        tilt(-1.0, -1.0),
    ];
    let sine = Builtin::Sine(Sine {
        amplitude: 1.0,
        frequency: 1.0,
        axis: Vec3::X,
    });
    let s = mesh(tilted.clone(), sine).stats();
    assert_eq!((s.walk, s.columns_cross), (0, 2), "{s:?}");
    assert_eq!(s.general, 2);
    // The same normals under a constant displacement: a thin shell above the crossing, whose
    // walls do not twist (heights do not change across a cell).
    let s = mesh(tilted, Builtin::Constant(Constant(1.0))).stats();
    assert_eq!(s.walk, 2, "{s:?}");
    // Flat normals: the walk.
    assert_eq!(mesh(vec![Vec3::Z; 4], small()).stats().walk, 2);
}

/// The stress suite's table of bad constructions (`microwalk::lab::stress::bad_inputs`, which adds
/// slivers, tiny normals, `u32::MAX` indices, infinite and NaN displacements): each is its own
/// error with the expected text.
#[test]
fn the_stress_suite_bad_inputs_give_their_errors() {
    for b in microwalk::lab::stress::bad_inputs() {
        let text = DisplacedMesh::new(b.data, b.n, b.displacement)
            .map(|_| ())
            .expect_err(b.name)
            .to_string();
        assert!(
            text.contains(b.expected),
            "{}: got {text:?}, expected {:?}",
            b.name,
            b.expected
        );
    }
}

/// Errors beyond the constructor: patches that do not divide N, pretess over its memory
/// budget, OBJ files that cannot be used, and height-map files that cannot be used.
#[test]
fn other_construction_errors_name_the_problem() {
    let mesh = DisplacedMesh::new(good(), 12, Builtin::Constant(Constant(0.01))).unwrap();
    let text = mesh.with_patches(5).map(|_| ()).unwrap_err().to_string();
    assert!(
        text.contains("5 patches a side do not divide the grid resolution N = 12"),
        "{text}"
    );
    let mesh = DisplacedMesh::new(good(), MAX_N, Builtin::Constant(Constant(0.01))).unwrap();
    let device = microwalk::embree::Device::new().unwrap();
    let err = microwalk::pretess::geometry(&device, &mesh, 1 << 30).unwrap_err();
    assert!(matches!(err, Error::TooLarge { .. }), "{err}");
    assert!(
        err.to_string()
            .contains("pretess at N = 32768 of 2 triangles needs"),
        "{err}"
    );

    let dir = std::env::temp_dir().join(format!("microwalk-mesh-errors-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let obj_err =
        |p: &std::path::Path| microwalk::lab::scenes::load_obj(p).unwrap_err().to_string();
    let missing = dir.join("missing.obj");
    let text = obj_err(&missing);
    assert!(
        text.starts_with("mesh file") && text.contains("missing.obj"),
        "{text}"
    );
    let points = dir.join("points.obj");
    std::fs::write(&points, "v 0 0 0\nv 1 0 0\n").unwrap();
    let text = obj_err(&points);
    assert!(
        text.contains("points.obj") && text.contains("no triangles"),
        "{text}"
    );

    use microwalk::displacement::HeightMap;
    let map_err = |p: &std::path::Path, amp: f32| HeightMap::open(p, amp, 0.0).unwrap_err();
    type Make = Box<dyn Fn(&std::path::Path)>;
    let cases: Vec<(&str, Make, f32, &str)> = vec![
        (
            "a directory",
            Box::new(|p| std::fs::create_dir_all(p).unwrap()),
            1.0,
            "cannot",
        ),
        (
            "empty.png",
            Box::new(|p| std::fs::write(p, b"").unwrap()),
            1.0,
            "cannot",
        ),
        (
            "truncated.png",
            Box::new(|p| {
                let img = image::GrayImage::from_raw(8, 8, vec![7u8; 64]).unwrap();
                img.save(p).unwrap();
                let bytes = std::fs::read(p).unwrap();
                std::fs::write(p, &bytes[..bytes.len() / 2]).unwrap();
            }),
            1.0,
            "cannot decode image",
        ),
        (
            "rgba16.png",
            Box::new(|p| {
                image::ImageBuffer::<image::Rgba<u16>, _>::from_raw(1, 1, vec![1u16, 2, 3, 4])
                    .unwrap()
                    .save(p)
                    .unwrap()
            }),
            1.0,
            "not a grayscale image: colour type Rgba16",
        ),
        (
            "nan-amplitude.png",
            Box::new(|p| {
                image::GrayImage::from_raw(1, 1, vec![1u8])
                    .unwrap()
                    .save(p)
                    .unwrap()
            }),
            f32::NAN,
            "must be finite",
        ),
    ];
    for (name, make, amp, expected) in cases {
        let path = dir.join(name);
        make(&path);
        let err = map_err(&path, amp);
        assert!(
            matches!(&err, Error::HeightMap { path: p, .. } if *p == path),
            "{err:?}"
        );
        let text = err.to_string();
        assert!(
            text.contains(name) && text.contains(expected),
            "{name}: {text}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
