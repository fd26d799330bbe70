//! `camera-localizer sim` refuses an invalid scenario naming the field.

#[test]
fn an_invalid_camera_table_is_refused_naming_the_field() {
    let dir = std::env::temp_dir().join(format!("adrfc-camera-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper.toml"
    ))
    .unwrap()
        + "\n[camera]\ndropout = 1.5\n";
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, text).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_camera-localizer"))
        .args(["sim", "--scenario", bad.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("camera.dropout") && err.contains("bad.toml"),
        "{err}"
    );
}
