//! `data-fetch.sh` end to end: a local HTTP mirror (python3 -m http.server), corrupted,
//! missing and unreachable files, interruption, re-runs and `--from`.
#![cfg(unix)]

mod common;

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{shared_data_dir, victoria_park_dir};

const DETECTIONS: [&str; 3] = ["inputs.dat", "measurements.dat", "gps.dat"];

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data-fetch.sh")
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A `python3 -m http.server` serving a folder; killed on drop.
struct Server {
    child: Child,
    port: u16,
}

impl Server {
    fn start(dir: &Path) -> Server {
        let port = free_port();
        let child = Command::new("python3")
            .args(["-m", "http.server", "--bind", "127.0.0.1", &port.to_string()])
            .current_dir(dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("python3 is needed for this test");
        let server = Server { child, port };
        let deadline = Instant::now() + Duration::from_secs(20);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "http.server did not start on port {port}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        server
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn run(args: &[&str]) -> Output {
    let out = Command::new("bash").arg(script()).args(args).output().unwrap();
    eprintln!(
        "$ data-fetch.sh {}\n{}{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// File names in `dir`, sorted (dot files included).
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

/// A folder holding copies of the detections files.
fn mirror_dir() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    for f in DETECTIONS {
        std::fs::copy(victoria_park_dir().join(f), d.path().join(f)).unwrap();
    }
    d
}

fn same_bytes(a: &Path, b: &Path) -> bool {
    std::fs::read(a).unwrap() == std::fs::read(b).unwrap()
}

#[test]
fn downloads_verify_and_reruns_skip() {
    let mirror = mirror_dir();
    let server = Server::start(mirror.path());
    let dest = tempfile::tempdir().unwrap();
    let dest_s = dest.path().to_str().unwrap();
    let out = run(&["--base-url", &server.url(), "--dest", dest_s]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        listing(dest.path()),
        ["gps.dat", "inputs.dat", "measurements.dat"]
    );
    for f in DETECTIONS {
        assert!(same_bytes(&dest.path().join(f), &victoria_park_dir().join(f)));
        assert!(text(&out).contains(&format!("ok     {f}")));
    }
    // The result loads.
    assert_eq!(
        vpslam::data::load(dest.path(), None).unwrap().events.len(),
        61_945 + 7_230 + 4_466
    );

    let again = run(&["--base-url", &server.url(), "--dest", dest_s]);
    assert!(again.status.success());
    for f in DETECTIONS {
        assert!(
            text(&again).contains(&format!("skip   {f} (present, verified)")),
            "{}",
            text(&again)
        );
    }
    assert!(!text(&again).contains("get "));
}

#[test]
fn corrupted_file_is_rejected_and_deleted() {
    let mirror = mirror_dir();
    let path = mirror.path().join("measurements.dat");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[1000] = if bytes[1000] == b'1' { b'2' } else { b'1' };
    std::fs::write(&path, &bytes).unwrap();
    let server = Server::start(mirror.path());
    let dest = tempfile::tempdir().unwrap();
    let out = run(&[
        "--base-url",
        &server.url(),
        "--dest",
        dest.path().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let url = format!("{}/measurements.dat", server.url());
    assert!(
        stderr.contains(&format!("measurements.dat from {url} does not verify")),
        "{stderr}"
    );
    assert!(
        stderr.contains(
            "sha256 expected b0737e2d312cbb80d466a8f1d6048e11dd06939a5ffb63becc8b954cde149746, got "
        ),
        "{stderr}"
    );
    assert!(
        stderr.contains("git blob id expected 080b7a2ed09e4a5604e5c2749634423f83e8599f, got "),
        "{stderr}"
    );
    // Only the file verified before it is there; nothing partial.
    assert_eq!(listing(dest.path()), ["inputs.dat"]);
}

#[test]
fn missing_file_and_unreachable_mirror_fail_cleanly() {
    let mirror = mirror_dir();
    std::fs::remove_file(mirror.path().join("gps.dat")).unwrap();
    let server = Server::start(mirror.path());
    let dest = tempfile::tempdir().unwrap();
    let out = run(&[
        "--base-url",
        &server.url(),
        "--dest",
        dest.path().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!(
            "could not download gps.dat from {}/gps.dat",
            server.url()
        )),
        "{stderr}"
    );
    assert_eq!(listing(dest.path()), ["inputs.dat", "measurements.dat"]);

    let dest = tempfile::tempdir().unwrap();
    let url = format!("http://127.0.0.1:{}", free_port());
    let out = run(&["--base-url", &url, "--dest", dest.path().to_str().unwrap()]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("could not download inputs.dat") && stderr.contains("--from DIR"),
        "{stderr}"
    );
    assert!(listing(dest.path()).is_empty());
}

/// A mirror that sends the start of a long response, then stalls.
fn stalling_server() -> (u16, std::thread::JoinHandle<()>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let handle = std::thread::spawn(move || {
        if let Ok((mut s, _)) = listener.accept() {
            let mut buf = [0u8; 4096];
            let _ = s.read(&mut buf);
            let _ = s.write_all(b"HTTP/1.0 200 OK\r\nContent-Length: 50000000\r\n\r\n");
            let _ = s.write_all(&vec![b'1'; 200_000]);
            let _ = s.flush();
            // Hold the connection until the client goes away.
            let _ = s.set_read_timeout(Some(Duration::from_secs(30)));
            let _ = s.read(&mut buf);
        }
    });
    (port, handle)
}

#[test]
fn interrupted_download_leaves_nothing() {
    let (port, server) = stalling_server();
    let dest = tempfile::tempdir().unwrap();
    let mut child = Command::new("bash")
        .arg(script())
        .args([
            "--base-url",
            &format!("http://127.0.0.1:{port}"),
            "--dest",
            dest.path().to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0)
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while !listing(dest.path()).iter().any(|f| f.contains(".part.")) {
        assert!(Instant::now() < deadline, "no partial download appeared");
        std::thread::sleep(Duration::from_millis(20));
    }
    // Like Ctrl-C: signal the script's own process group (the script and its curl).
    let pgid = format!("-{}", child.id());
    let status = Command::new("kill")
        .args(["-TERM", "--", &pgid])
        .status()
        .unwrap();
    assert!(status.success());
    let exit = child.wait().unwrap();
    assert!(!exit.success());
    assert!(listing(dest.path()).is_empty(), "left {:?}", listing(dest.path()));
    let _ = TcpStream::connect(("127.0.0.1", port)); // unblock accept if still waiting
    drop(server);
}

#[test]
fn from_copies_verifies_and_names_missing_files() {
    let shared = victoria_park_dir();
    let shared_s = shared.to_str().unwrap();
    let dest = tempfile::tempdir().unwrap();
    let dest_s = dest.path().join("vp");
    let dest_s = dest_s.to_str().unwrap();
    let maps = dest.path().join("sim");
    let maps_s = maps.to_str().unwrap();
    let out = run(&[
        "--from",
        shared_s,
        "--dest",
        dest_s,
        "--maps",
        "--maps-dest",
        maps_s,
    ]);
    assert!(out.status.success(), "{}", text(&out));
    // The detections set, and the raw laser samples the --from folder carries.
    assert_eq!(
        listing(Path::new(dest_s)),
        ["gps.dat", "inputs.dat", "laser-samples", "measurements.dat"]
    );
    assert!(same_bytes(
        &Path::new(dest_s).join("laser-samples/scans_08.txt"),
        &shared.join("laser-samples/scans_08.txt")
    ));
    // Maps found next to the --from folder, CSVs included.
    let sim = shared_data_dir().join("simulator");
    for f in [
        "example_webmap.mat",
        "example_densemap.mat",
        "example_densemap_landmarks.csv",
    ] {
        assert!(same_bytes(&maps.join(f), &sim.join(f)), "{f}");
    }
    assert_eq!(listing(&maps).len(), 6);

    // The ASCII set's LASER.txt is not in the shared copy: named, after the rest arrived.
    let out = run(&["--from", shared_s, "--dest", dest_s, "--set", "detections,ascii"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("LASER.txt is missing from {shared_s}")),
        "{stderr}"
    );
    assert!(text(&out).contains("skip   inputs.dat") && text(&out).contains("ok     DRS.txt"));
    assert!(!listing(Path::new(dest_s)).iter().any(|f| f.starts_with('.')));

    // A damaged file already in place is replaced by a verified copy.
    let target = Path::new(dest_s).join("gps.dat");
    std::fs::write(&target, b"damaged").unwrap();
    let out = run(&["--from", shared_s, "--dest", dest_s]);
    assert!(out.status.success());
    assert!(
        text(&out).contains("redo   gps.dat: present but does not verify (size expected 147378 bytes, got 7")
    );
    assert!(same_bytes(&target, &shared.join("gps.dat")));

    // A damaged local copy is rejected like a download.
    let local = tempfile::tempdir().unwrap();
    std::fs::write(local.path().join("aa3_dr.mat"), b"MATLAB 5.0 MAT-file").unwrap();
    std::fs::copy(shared.join("aa3_gpsx.mat"), local.path().join("aa3_gpsx.mat")).unwrap();
    let out = run(&[
        "--from",
        local.path().to_str().unwrap(),
        "--dest",
        dest_s,
        "--set",
        "matlab",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("aa3_dr.mat from"));
    assert!(!Path::new(dest_s).join("aa3_dr.mat").exists());
}

#[test]
fn usage_errors_exit_2() {
    for args in [&["--set", "lidar"][..], &["--bogus"], &["--dest"]] {
        let out = run(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("see --help"));
    }
    let out = run(&["--help"]);
    assert!(out.status.success() && text(&out).contains("--base-url URL"));
}

const SATELLITE: [&str; 2] = ["VictoriaParkSatellite.png", "VictoriaParkSatellite_lowRes.png"];

/// The data folder's satellite images (`--set all` puts them there).
fn satellite_dir() -> PathBuf {
    victoria_park_dir().join("satellite")
}

#[test]
fn satellite_images_download_verify_and_rerun() {
    // A mirror laid out like the upstream's data/VictoriaPark/: the images beside the data.
    let mirror = mirror_dir();
    for f in SATELLITE {
        std::fs::copy(satellite_dir().join(f), mirror.path().join(f)).unwrap();
    }
    let server = Server::start(mirror.path());
    let dest = tempfile::tempdir().unwrap();
    let dest_s = dest.path().to_str().unwrap();
    // --satellite adds the images to the default set.
    let out = run(&["--satellite", "--base-url", &server.url(), "--dest", dest_s]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        listing(dest.path()),
        ["gps.dat", "inputs.dat", "measurements.dat", "satellite"]
    );
    assert_eq!(listing(&dest.path().join("satellite")), SATELLITE);
    for f in SATELLITE {
        assert!(same_bytes(
            &dest.path().join("satellite").join(f),
            &satellite_dir().join(f)
        ));
        assert!(
            text(&out).contains(&format!("get    satellite/{f} <- {}/{f}", server.url())),
            "{}",
            text(&out)
        );
        assert!(text(&out).contains(&format!("ok     satellite/{f}")));
    }
    // `--set satellite` alone fetches only the images; present and verified, they are skipped.
    let again = run(&[
        "--set",
        "satellite",
        "--base-url",
        &server.url(),
        "--dest",
        dest_s,
    ]);
    assert!(again.status.success(), "{}", text(&again));
    for f in SATELLITE {
        assert!(text(&again).contains(&format!("skip   satellite/{f} (present, verified)")));
    }
    assert!(!text(&again).contains("inputs.dat"), "{}", text(&again));
}

#[test]
fn corrupted_satellite_image_is_rejected_and_deleted() {
    let mirror = tempfile::tempdir().unwrap();
    for f in SATELLITE {
        std::fs::copy(satellite_dir().join(f), mirror.path().join(f)).unwrap();
    }
    // Same size, one byte changed: only the hashes can tell.
    let path = mirror.path().join(SATELLITE[0]);
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[5000] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    let server = Server::start(mirror.path());
    let dest = tempfile::tempdir().unwrap();
    let out = run(&[
        "--set",
        "satellite",
        "--base-url",
        &server.url(),
        "--dest",
        dest.path().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!(
            "satellite/VictoriaParkSatellite.png from {}/VictoriaParkSatellite.png does not verify",
            server.url()
        )),
        "{stderr}"
    );
    assert!(
        stderr.contains(
            "sha256 expected 39bbc4123c6d7cfcc8ce7577bb7af0e75bda421dd1016c4669952e4651e4a653, got "
        ),
        "{stderr}"
    );
    assert!(
        stderr.contains("git blob id expected 65cd26b7fe2c454e8f7ed50a482b2648ef105bce, got "),
        "{stderr}"
    );
    assert!(!stderr.contains("size expected"), "{stderr}");
    // Nothing partial, and not the damaged image.
    assert!(listing(&dest.path().join("satellite")).is_empty());
}

#[test]
fn from_copies_the_satellite_folder() {
    let shared = victoria_park_dir();
    let dest = tempfile::tempdir().unwrap();
    let dest_s = dest.path().join("vp");
    let dest_s = dest_s.to_str().unwrap();
    let out = run(&[
        "--from",
        shared.to_str().unwrap(),
        "--dest",
        dest_s,
        "--set",
        "satellite",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains(&format!(
        "copy   satellite/VictoriaParkSatellite.png <- {}/satellite/VictoriaParkSatellite.png",
        shared.display()
    )));
    for f in SATELLITE {
        assert!(same_bytes(
            &Path::new(dest_s).join("satellite").join(f),
            &satellite_dir().join(f)
        ));
    }

    // A copy without satellite/: an error naming the file, or with --available a note.
    let bare = mirror_dir();
    let bare_s = bare.path().to_str().unwrap();
    let dest2 = tempfile::tempdir().unwrap();
    let dest2_s = dest2.path().to_str().unwrap();
    let out = run(&["--from", bare_s, "--dest", dest2_s, "--satellite"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains(&format!(
            "satellite/VictoriaParkSatellite.png is missing from {bare_s}"
        )),
        "{}",
        text(&out)
    );
    let out = run(&["--from", bare_s, "--dest", dest2_s, "--satellite", "--available"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains(&format!(
        "note   satellite/VictoriaParkSatellite.png not in {bare_s}, skipped"
    )));
    assert!(listing(&dest2.path().join("satellite")).is_empty());
}
