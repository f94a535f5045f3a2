//! Dataset readers on the real sequences in ../shared/datasets and on small folders made here.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use std::path::Path;

use remar_core::{
    camera::CameraModel,
    dataset::{self, CameraSpec, DatasetKind, DatasetSpec},
    nalgebra::{Isometry3, Vector3},
    RgbImage,
};

#[test]
fn tum_fr1_rpy_window() {
    let path = support::shared_dataset("tum_fr1_rpy_330_529");
    let mut data =
        dataset::open(&DatasetSpec::new(DatasetKind::Tum, &path), Path::new("")).unwrap();
    let info = data.info.clone();
    assert_eq!(info.frame_count, Some(200));
    assert_eq!((info.camera.width, info.camera.height), (640, 480));
    let CameraModel::Pinhole(p) = info.camera.model else {
        panic!("freiburg1 is a pinhole camera")
    };
    assert_eq!(
        (p.fx, p.fy, p.cx, p.cy),
        (517.306408, 516.469215, 318.643040, 255.313989)
    );
    assert_eq!(
        (p.k1, p.k2, p.p1, p.p2, p.k3),
        (0.262383, -0.953104, -0.005358, 0.002628, 1.163314)
    );
    // The motion capture has a 130 ms gap: three frames have no pose within 20 ms.
    assert_eq!(info.ground_truth_frames(), 197);
    let first = data.next().unwrap().unwrap();
    assert_eq!((first.index, first.timestamp), (0, 1305031240.529672));
    assert_eq!(first.image.width(), 640);
    assert!(first.depth.is_none());
    assert_eq!(data.count(), 199);
}

#[test]
fn tum_ground_truth_is_the_nearest_pose() {
    let path = support::shared_dataset("tum_fr1_rpy_330_529");
    let info = dataset::open(&DatasetSpec::new(DatasetKind::Tum, &path), Path::new(""))
        .unwrap()
        .info;
    let poses = remar_core::formats::tum::read_tum(&path.join("groundtruth.txt")).unwrap();
    let t = info.timestamps[0];
    let nearest = poses
        .iter()
        .min_by(|a, b| (a.timestamp - t).abs().total_cmp(&(b.timestamp - t).abs()))
        .unwrap();
    let given = info.ground_truth[0].unwrap();
    assert_eq!(given, nearest.world_from_camera);
}

#[test]
fn euroc_start_with_distortion_and_partial_ground_truth() {
    let path = support::shared_dataset("euroc_v101_start");
    let mut data =
        dataset::open(&DatasetSpec::new(DatasetKind::Euroc, &path), Path::new("")).unwrap();
    let info = data.info.clone();
    assert_eq!(info.frame_count, Some(95));
    assert_eq!((info.camera.width, info.camera.height), (752, 480));
    let CameraModel::Pinhole(p) = info.camera.model else {
        panic!("pinhole")
    };
    assert_eq!(
        (p.fx, p.fy, p.cx, p.cy),
        (458.654, 457.296, 367.215, 248.375)
    );
    assert_eq!(
        (p.k1, p.k2, p.p1, p.p2, p.k3),
        (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0)
    );
    assert_eq!(info.ground_truth_frames(), 74);
    // The ground truth starts at frame 21.
    assert!(info.ground_truth[20].is_none() && info.ground_truth[21].is_some());
    let frame = data.next().unwrap().unwrap();
    assert!((frame.timestamp - 1403715273.262143).abs() < 1e-6);
    let [r, g, b] = frame.image.data()[1000];
    assert!(
        r == g && g == b,
        "grey images are replicated to three channels"
    );
}

#[test]
fn euroc_range_selects_frames_and_their_ground_truth() {
    let path = support::shared_dataset("euroc_v101_start");
    let mut spec = DatasetSpec::new(DatasetKind::Euroc, &path);
    spec.range = Some([20, 30]);
    let mut data = dataset::open(&spec, Path::new("")).unwrap();
    assert_eq!(data.info.frame_count, Some(10));
    assert_eq!(data.info.ground_truth_frames(), 9);
    assert_eq!(data.next().unwrap().unwrap().index, 20);
}

#[test]
fn missing_dataset_names_the_path() {
    let error = dataset::open(
        &DatasetSpec::new(DatasetKind::Tum, "/no/such/sequence"),
        Path::new(""),
    )
    .err()
    .unwrap();
    assert_eq!(
        error.to_string(),
        "dataset path /no/such/sequence does not exist"
    );
}

fn write_images(dir: &Path, names: &[String], size: (u32, u32)) {
    for (i, name) in names.iter().enumerate() {
        let mut image = RgbImage::filled(size.0, size.1, [0, 0, 0]);
        image.set(i as u32, 0, [255, 255, 255]);
        image.write_png(&dir.join(name)).unwrap();
    }
}

#[test]
fn kitti_odometry_layout() {
    let root = tempfile::tempdir().unwrap();
    let sequence = root.path().join("sequences").join("07");
    std::fs::create_dir_all(sequence.join("image_0")).unwrap();
    std::fs::create_dir_all(root.path().join("poses")).unwrap();
    let names: Vec<String> = (0..3).map(|i| format!("{i:06}.png")).collect();
    write_images(&sequence.join("image_0"), &names, (20, 10));
    std::fs::write(
        sequence.join("times.txt"),
        "0.000000e+00\n1.037359e-01\n2.073693e-01\n",
    )
    .unwrap();
    std::fs::write(
        sequence.join("calib.txt"),
        "P0: 7.070912e+02 0.000000e+00 6.018873e+02 0.000000e+00 0.000000e+00 7.070912e+02 1.831104e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n",
    )
    .unwrap();
    std::fs::write(
        root.path().join("poses").join("07.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0.5\n0 -1 0 1 1 0 0 0 0 0 1 1.0\n",
    )
    .unwrap();
    let mut data = dataset::open(
        &DatasetSpec::new(DatasetKind::Kitti, &sequence),
        Path::new(""),
    )
    .unwrap();
    let info = data.info.clone();
    assert_eq!(info.frame_count, Some(3));
    assert_eq!(
        info.camera.intrinsics(),
        (707.0912, 707.0912, 601.8873, 183.1104)
    );
    assert_eq!((info.camera.width, info.camera.height), (20, 10));
    assert_eq!(info.ground_truth_frames(), 3);
    let third = info.ground_truth[2].unwrap();
    assert!((third.translation.vector - Vector3::new(1.0, 0.0, 1.0)).norm() < 1e-12);
    assert!(
        (third * Vector3::x() - Vector3::y()).norm() < 1e-12,
        "rotation of 90° about z"
    );
    assert!((info.timestamps[1] - 0.1037359).abs() < 1e-12);
    assert_eq!(
        data.nth(1).unwrap().unwrap().image.get(1, 0),
        Some(&[255, 255, 255])
    );

    std::fs::write(
        root.path().join("poses").join("07.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let error = dataset::open(
        &DatasetSpec::new(DatasetKind::Kitti, &sequence),
        Path::new(""),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        error.contains("07.txt") && error.contains("1 poses for 3 images"),
        "{error}"
    );
}

#[test]
fn image_folder_with_camera_from_config_and_corrupt_image_error() {
    let dir = tempfile::tempdir().unwrap();
    let names: Vec<String> = ["b.png", "a.png", "c.png"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    write_images(dir.path(), &names, (8, 6));
    let mut spec = DatasetSpec::new(DatasetKind::Images, dir.path());
    spec.fps = Some(10.0);
    spec.camera = Some(CameraSpec::from_camera(&remar_core::Camera::pinhole(
        8,
        6,
        remar_core::Pinhole::ideal(5.0, 5.0, 3.5, 2.5),
    )));
    let mut data = dataset::open(&spec, Path::new("")).unwrap();
    assert_eq!(data.info.timestamps, vec![0.0, 0.1, 0.2]);
    // Name order: a.png was written second, so its white pixel is at x = 1.
    assert_eq!(
        data.next().unwrap().unwrap().image.get(1, 0),
        Some(&[255, 255, 255])
    );

    std::fs::write(dir.path().join("d.png"), b"\x89PNG broken").unwrap();
    let data = dataset::open(&spec, Path::new("")).unwrap();
    let error = data.last().unwrap().err().unwrap().to_string();
    assert!(error.contains("d.png"), "{error}");
}

#[test]
fn image_of_the_wrong_size_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_images(dir.path(), &["a.png".to_string()], (8, 6));
    let mut spec = DatasetSpec::new(DatasetKind::Images, dir.path());
    spec.camera = Some(CameraSpec::from_camera(&remar_core::Camera::pinhole(
        640,
        480,
        remar_core::Pinhole::ideal(5.0, 5.0, 3.5, 2.5),
    )));
    let mut data = dataset::open(&spec, Path::new("")).unwrap();
    let error = data.next().unwrap().err().unwrap().to_string();
    assert!(
        error.contains("a.png") && error.contains("8×6") && error.contains("640×480"),
        "{error}"
    );
}

#[test]
fn ground_truth_file_in_tum_format_replaces_the_datasets_own() {
    let path = support::shared_dataset("euroc_v101_start");
    let info = dataset::open(&DatasetSpec::new(DatasetKind::Euroc, &path), Path::new(""))
        .unwrap()
        .info;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("gt.tum");
    let poses: Vec<_> = info.timestamps[..5]
        .iter()
        .map(|&t| remar_core::formats::tum::StampedPose {
            timestamp: t,
            world_from_camera: Isometry3::translation(t, 0.0, 0.0),
        })
        .collect();
    remar_core::formats::tum::write_tum(&file, &poses).unwrap();
    let mut spec = DatasetSpec::new(DatasetKind::Euroc, &path);
    spec.ground_truth = Some(file);
    let info = dataset::open(&spec, Path::new("")).unwrap().info;
    assert_eq!(info.ground_truth_frames(), 5);
    assert!(info.ground_truth[0].is_some() && info.ground_truth[5].is_none());
}

#[cfg(feature = "opencv")]
#[test]
fn video_file_through_opencv() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("clip.avi");
    let frames: Vec<RgbImage> = (0..12u8)
        .map(|i| RgbImage::filled(64, 48, [20 * i, 20 * i, 20 * i]))
        .collect();
    remar_core::formats::video::write_video(&file, &frames, 20.0).unwrap();
    let mut spec = DatasetSpec::new(DatasetKind::Video, &file);
    spec.camera = Some(CameraSpec::from_camera(&remar_core::Camera::pinhole(
        64,
        48,
        remar_core::Pinhole::ideal(50.0, 50.0, 31.5, 23.5),
    )));
    spec.range = Some([2, 10]);
    let data = dataset::open(&spec, Path::new("")).unwrap();
    assert_eq!(data.info.frame_count, Some(8));
    let frames: Vec<_> = data.map(|f| f.unwrap()).collect();
    assert_eq!(frames.len(), 8);
    assert_eq!(frames[0].index, 2);
    // Frame i is filled with grey level 20·i (MJPEG is lossy: within a few levels).
    let [r, _, _] = frames[1].image.data()[64 * 24 + 32];
    assert!((i32::from(r) - 60).abs() <= 4, "{r}");
}

#[cfg(not(feature = "opencv"))]
#[test]
fn video_without_opencv_says_how_to_get_it() {
    let error = dataset::open(
        &DatasetSpec::new(DatasetKind::Video, "/etc/hostname"),
        Path::new(""),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(error.contains("--features opencv"), "{error}");
}

#[test]
fn middlebury_temple_ring_reads_its_cameras_and_the_object_is_in_every_view() {
    let path = support::shared_dataset("middlebury_temple_sparse_ring");
    let mut data = dataset::open(
        &DatasetSpec::new(DatasetKind::Middlebury, &path),
        Path::new(""),
    )
    .unwrap();
    let info = data.info.clone();
    assert_eq!(info.frame_count, Some(16));
    assert_eq!((info.camera.width, info.camera.height), (640, 480));
    assert_eq!(info.camera.intrinsics(), (1520.4, 1525.9, 302.32, 246.87));
    assert_eq!(info.ground_truth_frames(), 16);
    // The centre of the README's bounding box lies in front of every camera, inside its image.
    let centre = remar_core::nalgebra::Point3::new(
        (-0.073568 + 0.028855) / 2.0,
        (0.021728 + 0.181892) / 2.0,
        (-0.012445 + 0.062736) / 2.0,
    );
    for (i, pose) in info.ground_truth.iter().enumerate() {
        let in_camera = pose.unwrap().inverse() * centre;
        let pixel = info.camera.project(&in_camera.coords).unwrap();
        assert!(info.camera.contains(&pixel), "view {i}: {pixel}");
    }
    let first = data.next().unwrap().unwrap();
    assert_eq!((first.image.width(), first.image.height()), (640, 480));
    // The par file can be named directly.
    let file = path.join("templeSR_par.txt");
    let direct = dataset::open(
        &DatasetSpec::new(DatasetKind::Middlebury, &file),
        Path::new(""),
    )
    .unwrap();
    assert_eq!(direct.info.frame_count, Some(16));
}

#[test]
fn middlebury_errors_name_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    write_images(dir.path(), &["a.png".to_string()], (8, 6));
    let par = dir.path().join("set_par.txt");
    let good = "a.png 10 0 4 0 10 3 0 0 1 1 0 0 0 1 0 0 0 1 0 0 1";
    let open = |text: &str| {
        std::fs::write(&par, text).unwrap();
        dataset::open(
            &DatasetSpec::new(DatasetKind::Middlebury, dir.path()),
            Path::new(""),
        )
        .map(|d| d.info)
    };
    let info = open(&format!("1\n{good}\n")).unwrap();
    assert_eq!((info.camera.width, info.camera.height), (8, 6));
    let cases = [
        (format!("2\n{good}\n"), "announces 2 images, 1 follow"),
        (
            format!("x\n{good}\n"),
            "line 1: expected the number of images",
        ),
        (
            "1\na.png 10 0 4 0 10 3 0 0 1 1 0 0 0 1 0 0 0 1 0 0\n".into(),
            "line 2: expected the image name and 21 numbers",
        ),
        (
            "1\na.png 10 0 4 0 10 3 0 0 1 1 0 0 0 1 0 0 0 1 0 nan 1\n".into(),
            "`nan` is not a finite number",
        ),
        (
            "1\na.png 10 0 4 0 10 3 0 0 1 2 0 0 0 1 0 0 0 1 0 0 1\n".into(),
            "R is not a rotation",
        ),
        (
            format!("2\n{good}\nb.png 11 0 4 0 10 3 0 0 1 1 0 0 0 1 0 0 0 1 0 0 1\n"),
            "line 3: its K differs",
        ),
    ];
    for (text, expected) in cases {
        let error = open(&text).err().unwrap().to_string();
        assert!(
            error.contains("set_par.txt") && error.contains(expected),
            "{error}"
        );
    }
}
