//! `replay --rerun` and `compare --rerun` (built only with `--features rerun`): the real
//! binary records a cut of Victoria Park, and the recording is read back with rerun's own
//! decoder and checked against the run folder written beside it (entity paths, rows per
//! entity, instances per row, timelines).

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::Path;

use predicates::prelude::*;
use re_log_encoding::Decoder;
use re_sdk::log::{Chunk, LogMsg};
use re_sdk::{StoreKind, TimelineName};

mod common;
use common::{victoria_park_dir, vpslam};

/// Laser frames replayed: over one piece of `world/path` ([`PATH_PIECE`] = 256 poses).
const FRAMES: usize = 300;
const PATH_PIECE: usize = 256;

/// One row of an entity: its `frame` and `time` (ns) when temporal, and the number of
/// instances of each component it holds.
#[derive(Debug, Default)]
struct Row {
    frame: Option<i64>,
    time_ns: Option<i64>,
    instances: BTreeMap<String, usize>,
}

/// A recording read back: per entity path (without the leading `/`), its rows.
#[derive(Debug, Default)]
struct Recording {
    entities: BTreeMap<String, Vec<Row>>,
    static_entities: BTreeSet<String>,
    stores: usize,
    blueprints: usize,
}

impl Recording {
    fn read(path: &Path) -> Recording {
        let f = std::io::BufReader::new(fs::File::open(path).expect("open recording"));
        let mut out = Recording::default();
        let frame = TimelineName::from_static_str("frame");
        let time = TimelineName::from_static_str("time");
        for msg in Decoder::<LogMsg>::decode_lazy(f) {
            match msg.expect("a valid RRD message") {
                LogMsg::SetStoreInfo(info) => {
                    if info.info.store_id.kind() == StoreKind::Recording {
                        out.stores += 1;
                    } else {
                        out.blueprints += 1;
                    }
                }
                // The layout (a blueprint store) is not the recording's data.
                LogMsg::ArrowMsg(store, _) if store.kind() != StoreKind::Recording => {}
                LogMsg::ArrowMsg(_, m) => {
                    let c = Chunk::from_arrow_msg(&m).expect("a valid chunk");
                    let name = c.entity_path().to_string().trim_start_matches('/').to_string();
                    if c.is_static() {
                        out.static_entities.insert(name.clone());
                    }
                    let frames = c.timelines().get(&frame).map(|t| t.times_raw().to_vec());
                    let times = c.timelines().get(&time).map(|t| t.times_raw().to_vec());
                    let rows = out.entities.entry(name).or_default();
                    for i in 0..c.num_rows() {
                        let mut row = Row {
                            frame: frames.as_ref().map(|f| f[i]),
                            time_ns: times.as_ref().map(|t| t[i]),
                            ..Row::default()
                        };
                        for col in c.components().0.values() {
                            let n = col.list_array.value_length(i);
                            if n > 0 {
                                row.instances
                                    .insert(col.descriptor.component.to_string(), n as usize);
                            }
                        }
                        rows.push(row);
                    }
                }
                LogMsg::BlueprintActivationCommand(_) => {}
            }
        }
        for rows in out.entities.values_mut() {
            rows.sort_by_key(|r| (r.frame, r.time_ns));
        }
        out
    }

    fn rows(&self, entity: &str) -> &[Row] {
        self.entities.get(entity).map(Vec::as_slice).unwrap_or_else(|| {
            panic!(
                "no entity {entity} in {:?}",
                self.entities.keys().collect::<Vec<_>>()
            )
        })
    }

    /// Instances of `component` in every row of `entity`, in time order.
    fn counts(&self, entity: &str, component: &str) -> Vec<usize> {
        self.rows(entity)
            .iter()
            .map(|r| r.instances.get(component).copied().unwrap_or(0))
            .collect()
    }

    /// The children of `root` (`root/NAME`), by name.
    fn children(&self, root: &str) -> Vec<&str> {
        let prefix = format!("{root}/");
        self.entities
            .keys()
            .filter_map(|k| k.strip_prefix(&prefix))
            .filter(|rest| !rest.contains('/'))
            .collect()
    }
}

fn csv_rows(p: &Path) -> Vec<BTreeMap<String, String>> {
    let mut r = csv::Reader::from_path(p).expect("csv");
    let header: Vec<String> = r.headers().expect("header").iter().map(str::to_string).collect();
    r.records()
        .map(|x| {
            header
                .iter()
                .cloned()
                .zip(x.expect("record").iter().map(str::to_string))
                .collect()
        })
        .collect()
}

fn no_temporaries(dir: &Path) {
    let left: Vec<_> = fs::read_dir(dir)
        .expect("ls")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(
        left.is_empty(),
        "temporary files left in {}: {left:?}",
        dir.display()
    );
}

/// Checks a recording against the run folder of the same replay.
fn check_against_run(rec: &Recording, run: &Path) {
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run.join("summary.json")).expect("summary")).expect("json");
    let scans = summary["scans"].as_u64().expect("scans") as usize;
    let steps = csv_rows(&run.join("steps.csv"));
    let map = csv_rows(&run.join("map.csv"));
    let gps = csv_rows(&run.join("gps.csv"));
    assert_eq!(steps.len(), scans);
    assert_eq!(rec.stores, 1, "one recording");
    assert!(rec.blueprints >= 1, "and its layout");

    // Every frame logs the pose, its ellipse, the map, the measurements and the numbers, on
    // both timelines, at the frame's time.
    for e in [
        "world/pose",
        "world/pose/ellipse",
        "world/landmarks",
        "world/measurements",
        "world/associations",
        "metrics/assoc_ms",
        "metrics/step_ms",
        "metrics/map_size",
        "metrics/joint_nis",
    ] {
        let rows = rec.rows(e);
        assert_eq!(rows.len(), scans, "{e}: one row per laser frame");
        for (k, (r, s)) in rows.iter().zip(&steps).enumerate() {
            assert_eq!(r.frame, Some(k as i64), "{e}: frame timeline");
            let t: f64 = s["time"].parse().expect("time");
            let ns = r.time_ns.expect("time timeline");
            assert!(
                (ns as f64 / 1e9 - t).abs() < 1e-6,
                "{e}: frame {k} at {ns} ns, steps.csv {t} s"
            );
        }
    }
    // Instances per frame: the map size, the measurements, one strip per measurement.
    let map_size: Vec<usize> = steps
        .iter()
        .map(|s| s["map_features"].parse().expect("n"))
        .collect();
    assert_eq!(rec.counts("world/landmarks", "Points2D:positions"), map_size);
    let measurements: Vec<usize> = steps
        .iter()
        .map(|s| s["measurements"].parse().expect("m"))
        .collect();
    assert_eq!(
        rec.counts("world/measurements", "Points2D:positions"),
        measurements
    );
    assert_eq!(
        rec.counts("world/associations", "LineStrips2D:strips"),
        measurements
    );
    assert_eq!(rec.counts("world/pose", "Arrows2D:vectors"), vec![1; scans]);
    assert_eq!(rec.counts("metrics/map_size", "Scalars:scalars"), vec![1; scans]);
    let total: usize = measurements.iter().sum();
    assert_eq!(total as u64, summary["measurements_used"].as_u64().expect("used"));

    // The path: pieces of at most 256 poses, one row per frame in all.
    let pieces = rec.children("world/path");
    let expected = if scans <= PATH_PIECE {
        1
    } else {
        1 + (scans - PATH_PIECE).div_ceil(PATH_PIECE - 1)
    };
    assert_eq!(pieces.len(), expected, "{pieces:?}");
    let path_rows: usize = pieces
        .iter()
        .map(|p| rec.rows(&format!("world/path/{p}")).len())
        .sum();
    assert_eq!(path_rows, scans);
    let first = rec.counts("world/path/0000", "LineStrips2D:strips");
    assert!(first.iter().all(|&n| n == 1));

    // Ellipses: every landmark ever created has one; the ones removed end with a row
    // without a strip, and the rest are exactly map.csv's.
    let ids: BTreeSet<String> = rec
        .children("world/ellipses")
        .into_iter()
        .map(str::to_string)
        .collect();
    let strips = |id: &str| rec.counts(&format!("world/ellipses/{id}"), "LineStrips2D:strips");
    let cleared: BTreeSet<String> = ids
        .iter()
        .filter(|id| strips(id).last() == Some(&0))
        .cloned()
        .collect();
    let in_map: BTreeSet<String> = map.iter().map(|m| m["id"].clone()).collect();
    let kept: BTreeSet<String> = ids.difference(&cleared).cloned().collect();
    assert_eq!(kept, in_map, "landmarks with an ellipse, not cleared");
    assert_eq!(
        cleared.len() as u64,
        summary["landmarks_removed"].as_u64().expect("removed"),
        "cleared ellipses"
    );
    assert_eq!(
        ids.len() as u64,
        summary["new"].as_u64().expect("new"),
        "one ellipse entity per landmark created"
    );
    for id in &ids {
        let rows = strips(id);
        let drawn = if cleared.contains(id) {
            &rows[..rows.len() - 1]
        } else {
            &rows[..]
        };
        assert!(
            !drawn.is_empty() && drawn.iter().all(|&n| n == 1),
            "ellipse {id}: {rows:?}"
        );
    }

    // GPS: one row per fix of gps.csv (points in pieces, and the error), at the fixes' times.
    let gps_pieces = rec.children("world/gps");
    let gps_rows: usize = gps_pieces
        .iter()
        .map(|p| rec.rows(&format!("world/gps/{p}")).len())
        .sum();
    assert_eq!(gps_rows, gps.len());
    let errors = rec.rows("metrics/gps_error_m");
    assert_eq!(errors.len(), gps.len());
    for (r, g) in errors.iter().zip(&gps) {
        let t: f64 = g["time"].parse().expect("time");
        assert!((r.time_ns.expect("time") as f64 / 1e9 - t).abs() < 1e-6);
        assert_eq!(r.frame, None, "GPS rows are on the time timeline only");
    }
    for e in ["legend", "summary", "world"] {
        assert!(rec.static_entities.contains(e), "static {e}");
    }
}

#[test]
fn replay_records_every_frame_and_the_recording_reads_back() {
    let out = tempfile::tempdir().expect("tempdir");
    let file = out.path().join("ocdjcbb.rrd");
    vpslam()
        .args(["replay", "--quiet", "--max-frames", &FRAMES.to_string(), "--data"])
        .arg(victoria_park_dir())
        .arg("--out")
        .arg(out.path().join("run"))
        .arg("--rerun")
        .arg(&file)
        .assert()
        .success();
    assert!(fs::metadata(&file).expect("recording written").len() > 0);
    no_temporaries(out.path());
    let rec = Recording::read(&file);
    check_against_run(&rec, &out.path().join("run"));
    assert_eq!(rec.rows("world/pose").len(), FRAMES);
}

#[test]
fn compare_records_one_file_per_method() {
    let out = tempfile::tempdir().expect("tempdir");
    let dir = out.path().join("rec");
    vpslam()
        .args([
            "compare",
            "--quiet",
            "--no-satellite",
            "--assoc",
            "ocdjcbb,icnn",
            "--max-frames",
            "120",
            "--data",
        ])
        .arg(victoria_park_dir())
        .arg("--out")
        .arg(out.path().join("cmp"))
        .arg("--rerun")
        .arg(&dir)
        .assert()
        .success();
    no_temporaries(out.path());
    no_temporaries(&dir);
    let mut names: Vec<String> = fs::read_dir(&dir)
        .expect("ls")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["icnn.rrd", "ocdjcbb.rrd"]);
    for m in ["ocdjcbb", "icnn"] {
        let rec = Recording::read(&dir.join(format!("{m}.rrd")));
        check_against_run(&rec, &out.path().join("cmp").join(m));
    }
}

#[test]
fn a_recording_in_a_missing_folder_is_refused_before_replaying() {
    let out = tempfile::tempdir().expect("tempdir");
    let run = out.path().join("run");
    vpslam()
        .args(["replay", "--quiet", "--max-frames", "5", "--data"])
        .arg(victoria_park_dir())
        .arg("--out")
        .arg(&run)
        .arg("--rerun")
        .arg(out.path().join("missing/x.rrd"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("missing").and(predicate::str::contains("does not exist")))
        .stderr(predicate::function(|s: &str| s.lines().count() == 1));
    assert!(!run.exists(), "nothing replayed or written");
    // A folder where the file should go.
    vpslam()
        .args(["replay", "--quiet", "--max-frames", "5", "--data"])
        .arg(victoria_park_dir())
        .arg("--out")
        .arg(&run)
        .arg("--rerun")
        .arg(out.path())
        .assert()
        .code(2)
        .stderr(predicate::str::contains("is a folder"));
    assert!(!run.exists());
    // compare: DIR may be new, but the folder it goes into must exist; a file is refused.
    vpslam()
        .args(["compare", "--quiet", "--max-frames", "5", "--data"])
        .arg(victoria_park_dir())
        .arg("--out")
        .arg(&run)
        .arg("--rerun")
        .arg(out.path().join("missing/rec"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("does not exist"));
    let file = out.path().join("a-file");
    fs::write(&file, b"x").expect("write");
    vpslam()
        .args(["compare", "--quiet", "--max-frames", "5", "--data"])
        .arg(victoria_park_dir())
        .arg("--out")
        .arg(&run)
        .arg("--rerun")
        .arg(&file)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("is a file"));
    assert!(!run.exists());
    assert_eq!(fs::read(&file).expect("read"), b"x");
}
