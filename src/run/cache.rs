//! The window cache of a run folder, `RUN_DIR/windows/`: one prediction file per window
//! (`w00000.npz`, DESIGN.md §3.2), a record beside each (`w00000.json`: timings and simulation
//! truth) and `cache.json`, the key the predictions were made with (scene, schedule, model
//! settings). A re-run with the same key reuses the windows; a different key is refused with the
//! fields that differ, so a cache is never silently mixed.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{ModelRecord, WindowRecord};
use crate::atomic;
use crate::error::{Error, Result};
use crate::window::{self, SparseWindow, Window, WindowFile, WindowPrediction};

/// The cache folder inside a run folder.
pub const WINDOWS_DIR: &str = "windows";
/// The cache key's file name inside the cache folder.
pub const CACHE_KEY: &str = "cache.json";

/// What the cached predictions were made from: a re-run reuses them only if all of it is equal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CacheKey {
    /// The scene folder (absolute).
    pub scene_dir: PathBuf,
    /// `L` of paper eq. (1).
    pub window_new: usize,
    /// `O` of paper eq. (1).
    pub window_overlap: usize,
    /// Names of the cameras, reference camera first.
    pub cameras: Vec<String>,
    /// Scene frame indices.
    pub frames: Vec<u32>,
    /// The model or import that made the predictions, with every setting.
    pub model: ModelRecord,
}

/// An open window cache whose key matches the run's.
#[derive(Clone, Debug)]
pub struct WindowCache {
    dir: PathBuf,
}

impl WindowCache {
    /// Opens `RUN_DIR/windows` for `key`: a new cache is created with the key; an existing one is
    /// reused if its key is equal and refused (exit 2) otherwise, naming every field that differs.
    /// A folder with window files but no key is refused too.
    pub fn open(run_dir: &Path, key: &CacheKey) -> Result<WindowCache> {
        Self::open_with(run_dir, key, false)
    }

    /// [`WindowCache::open`] for a scene that grows (`reconstruct --follow`): a cache whose key
    /// differs only in having fewer frames, the first of `key`'s, is reused and its key extended.
    pub fn open_growing(run_dir: &Path, key: &CacheKey) -> Result<WindowCache> {
        Self::open_with(run_dir, key, true)
    }

    fn open_with(run_dir: &Path, key: &CacheKey, growing: bool) -> Result<WindowCache> {
        let dir = run_dir.join(WINDOWS_DIR);
        let key_path = dir.join(CACHE_KEY);
        let wanted = serde_json::to_value(key)
            .map_err(|e| Error::Failed(format!("cannot serialise the cache key: {e}")))?;
        if key_path.exists() {
            let text = std::fs::read_to_string(&key_path)
                .map_err(|e| Error::input(&key_path, format!("cannot read the cache key: {e}")))?;
            let found: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| Error::input(&key_path, format!("not a talo cache key: {e}")))?;
            let differences = differences(&found, &wanted);
            let grown = growing
                && serde_json::from_value::<CacheKey>(found).is_ok_and(|found| {
                    key.frames.starts_with(&found.frames)
                        && CacheKey {
                            frames: key.frames.clone(),
                            ..found
                        } == *key
                });
            if grown && !differences.is_empty() {
                let json = serde_json::to_vec_pretty(&wanted)
                    .map_err(|e| Error::Failed(format!("cannot serialise the cache key: {e}")))?;
                atomic::write_bytes(&key_path, &json)?;
            } else if !differences.is_empty() {
                return Err(Error::Input(format!(
                    "{}: the cached window predictions were made with different settings (cache → this run):\n  {}\nuse another run folder (-o), or delete {} to predict again",
                    key_path.display(),
                    differences.join("\n  "),
                    dir.display()
                )));
            }
        } else {
            if let Ok(entries) = std::fs::read_dir(&dir) {
                let stray = entries
                    .filter_map(|e| e.ok())
                    .find(|e| e.file_name().to_string_lossy().ends_with(".npz"));
                if let Some(stray) = stray {
                    return Err(Error::input(
                        &stray.path(),
                        format!(
                            "a window file without a cache key ({CACHE_KEY}): its settings are unknown (expected an empty or talo-made {WINDOWS_DIR}/ folder; delete it to predict again)"
                        ),
                    ));
                }
            }
            let json = serde_json::to_vec_pretty(&wanted)
                .map_err(|e| Error::Failed(format!("cannot serialise the cache key: {e}")))?;
            atomic::write_bytes(&key_path, &json)?;
        }
        Ok(WindowCache { dir })
    }

    /// The cache folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The prediction file of window `k`.
    pub fn prediction_path(&self, k: usize) -> PathBuf {
        self.dir.join(window::window_file_name(k))
    }

    /// The record file of window `k`.
    pub fn record_path(&self, k: usize) -> PathBuf {
        self.prediction_path(k).with_extension("json")
    }

    /// The record of window `k` if the window is cached (its record is written last).
    pub fn lookup(&self, k: usize) -> Result<Option<WindowRecord>> {
        let path = self.record_path(k);
        if !path.exists() || !self.prediction_path(k).exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::input(&path, format!("cannot read the window record: {e}")))?;
        let record = serde_json::from_str(&text)
            .map_err(|e| Error::input(&path, format!("not a talo window record: {e}")))?;
        Ok(Some(record))
    }

    /// Reads and validates the prediction of `window` for the alignment (its pixels of positive
    /// confidence held sparsely), checking that it is of the window's images;
    /// with the identity of the file it was read from. A file that is `known` (read and checked
    /// before) is not checked against its arrays' CRC-32s again. The errors name `named` where
    /// given (the file the window was imported from), else the cache's file.
    pub fn load(
        &self,
        window: &Window,
        known: Option<&WindowFile>,
        named: Option<&Path>,
    ) -> Result<(SparseWindow, WindowFile)> {
        let path = self.prediction_path(window.index);
        let named = named.unwrap_or(&path);
        let file = std::fs::File::open(&path)
            .map_err(|e| Error::input(named, format!("cannot read: {e}")))?;
        let (read, file) = window::read_sparse_window(named, file, known, None)?;
        read.prediction
            .check_images(window)
            .map_err(|why| Error::input(named, why))?;
        Ok((read, file))
    }

    /// Removes window `k` from the cache (its record first: the record marks it as cached).
    pub fn forget(&self, k: usize) {
        let _ = std::fs::remove_file(self.record_path(k));
        let _ = std::fs::remove_file(self.prediction_path(k));
    }

    /// Writes window `k`'s prediction atomically, keeping the pixels at and above the confidence
    /// `percentile` ([`window::write_confident`]). Write its record after it: the record marks
    /// the window as cached.
    pub fn write_prediction(
        &self,
        k: usize,
        prediction: &WindowPrediction,
        percentile: f64,
    ) -> Result<()> {
        let threshold = window::confidence_threshold(&prediction.conf, percentile);
        window::write_confident(&self.prediction_path(k), prediction, threshold)
    }

    /// Places the imported file `source` as window `k`'s prediction (its arrays and values are
    /// checked when the alignment first reads it):
    /// hard-linked where the file system allows, so that no bytes are copied, else copied. Any
    /// valid window file is a valid cache file, so it is kept as it is.
    pub fn import_prediction(&self, k: usize, source: &Path) -> Result<()> {
        let path = self.prediction_path(k);
        if atomic::link_file(source, &path).is_ok() {
            return Ok(());
        }
        let mut file = std::fs::File::open(source)
            .map_err(|e| Error::input(source, format!("cannot read: {e}")))?;
        atomic::write_file(&path, |out| std::io::copy(&mut file, out).map(drop))
    }

    /// Writes window `k`'s record atomically, after its prediction.
    pub fn write_record(&self, k: usize, record: &WindowRecord) -> Result<()> {
        let json = serde_json::to_vec_pretty(record)
            .map_err(|e| Error::Failed(format!("cannot serialise the window record: {e}")))?;
        atomic::write_bytes(&self.record_path(k), &json)
    }
}

/// Calls `each(k, load(k), read_next)` for `k` in `0..count`, in order, reading window `k + 1`
/// (on this thread) while `each` works on window `k` (on another): the windows' reads overlap the
/// work on them, and at most two are in memory. The read of window `k + 1` starts when `each`
/// calls `read_next` (when it returns at the latest), so that `each` can keep the read from
/// competing with the part of its work that must be quick. Stops at the first error, and where
/// `load` has no more windows (`None`: a followed scene that was stopped) after the window before.
pub fn for_each_prefetched<T: Send, E: Send>(
    count: usize,
    mut load: impl FnMut(usize) -> std::result::Result<Option<T>, E>,
    mut each: impl FnMut(usize, T, &dyn Fn()) -> std::result::Result<(), E> + Send,
) -> std::result::Result<(), E> {
    let Some(mut next) = (count > 0).then(|| load(0)).transpose()?.flatten() else {
        return Ok(());
    };
    for k in 0..count {
        let each = &mut each;
        // Called, or dropped as `each` returns: either lets the read go.
        let (go, called) = std::sync::mpsc::sync_channel::<()>(1);
        let (worked, loaded) = std::thread::scope(|scope| {
            let working = scope.spawn(move || {
                let read_next = || {
                    let _ = go.try_send(());
                };
                each(k, next, &read_next)
            });
            let _ = called.recv();
            let loaded = (k + 1 < count).then(|| load(k + 1)).transpose();
            let worked = working
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
            (worked, loaded)
        });
        worked?;
        match loaded?.flatten() {
            Some(prediction) => next = prediction,
            None => break,
        }
    }
    Ok(())
}

/// [`for_each_prefetched`] with the work on each window in two steps that overlap too:
/// `make(k, window, &mut item)` fills an item, which `take(k, &item)` then uses on a thread of its
/// own while the next window is made (and the one after read). At most two items are made, then
/// filled again, so that their memory is kept. Stops at the first error of any step.
pub fn for_each_prefetched_in_steps<T: Send, I: Default + Send, E: Send>(
    count: usize,
    mut load: impl FnMut(usize) -> std::result::Result<Option<T>, E>,
    mut make: impl FnMut(usize, T, &mut I) -> std::result::Result<(), E> + Send,
    mut take: impl FnMut(usize, &I) -> std::result::Result<(), E> + Send,
) -> std::result::Result<(), E> {
    std::thread::scope(|scope| {
        let (hand_over, handed) = std::sync::mpsc::sync_channel::<(usize, I)>(0);
        let (give_back, given_back) = std::sync::mpsc::channel::<I>();
        let taking = scope.spawn(move || {
            for (k, item) in handed {
                take(k, &item)?;
                // Refused only once the making has ended.
                let _ = give_back.send(item);
            }
            Ok(())
        });
        // The making owns the channels' other ends, and drops them when it ends. `None`: the
        // taking stopped, at the error it returns.
        let made = for_each_prefetched(
            count,
            |k| load(k).map_err(Some),
            move |k, window, read_next: &dyn Fn()| {
                read_next();
                let mut item = given_back.try_recv().unwrap_or_default();
                make(k, window, &mut item).map_err(Some)?;
                hand_over.send((k, item)).map_err(|_| None)
            },
        );
        let taken = taking
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        taken?;
        made.map_err(|e| e.expect("the making is refused only after an error of the taking"))
    })
}

/// `path: found → wanted` for every leaf where two JSON values differ.
fn differences(found: &serde_json::Value, wanted: &serde_json::Value) -> Vec<String> {
    fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        use serde_json::Value::Object;
        match (a, b) {
            (Object(x), Object(y)) if !x.is_empty() && !y.is_empty() => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                let null = serde_json::Value::Null;
                for key in keys {
                    let child = if path.is_empty() {
                        key.clone()
                    } else {
                        format!("{path}.{key}")
                    };
                    walk(
                        &child,
                        x.get(key).unwrap_or(&null),
                        y.get(key).unwrap_or(&null),
                        out,
                    );
                }
            }
            _ if a != b => out.push(format!("{path}: {} → {}", brief(a), brief(b))),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk("", found, wanted, &mut out);
    out
}

/// A JSON value for a message: in full if short, else its kind and size.
fn brief(value: &serde_json::Value) -> String {
    let text = value.to_string();
    match value {
        serde_json::Value::Object(map) if text.len() > 60 => format!("{{{} fields}}", map.len()),
        serde_json::Value::Array(items) if text.len() > 60 => format!("[{} values]", items.len()),
        _ => text,
    }
}

#[cfg(test)]
mod prefetch_tests {
    use super::{for_each_prefetched, for_each_prefetched_in_steps};

    #[test]
    fn every_window_is_worked_on_once_in_order_and_errors_or_the_end_of_input_stop_it() {
        let mut seen = Vec::new();
        let result: Result<(), String> = for_each_prefetched(
            5,
            |k| Ok(Some(k * 10)),
            |k, v, _| {
                seen.push((k, v));
                Ok(())
            },
        );
        assert!(result.is_ok());
        assert_eq!(seen, vec![(0, 0), (1, 10), (2, 20), (3, 30), (4, 40)]);
        let mut worked = 0;
        let failed: Result<(), String> = for_each_prefetched(
            5,
            |k| {
                if k == 3 {
                    Err(format!("cannot read {k}"))
                } else {
                    Ok(Some(k))
                }
            },
            |_, _, _| {
                worked += 1;
                Ok(())
            },
        );
        assert_eq!(failed, Err("cannot read 3".to_string()));
        assert_eq!(worked, 3, "windows 0..3 were worked on before the error");
        let stopped: Result<(), String> = for_each_prefetched(
            5,
            |k| Ok(Some(k)),
            |k, _, _| if k == 1 { Err("bad".into()) } else { Ok(()) },
        );
        assert_eq!(stopped, Err("bad".to_string()));
        // A load with no window ends the walk after the window before it, and is not called again.
        let (mut loads, mut ended) = (Vec::new(), Vec::new());
        let result: Result<(), String> = for_each_prefetched(
            usize::MAX,
            |k| {
                loads.push(k);
                Ok((k < 3).then_some(k))
            },
            |k, _, _| {
                ended.push(k);
                Ok(())
            },
        );
        assert_eq!(result, Ok(()));
        assert_eq!(ended, vec![0, 1, 2]);
        assert_eq!(loads, vec![0, 1, 2, 3]);
        let none: Result<(), String> = for_each_prefetched(
            4,
            |_| Ok(None::<usize>),
            |_, _, _| panic!("no window to work on"),
        );
        assert_eq!(none, Ok(()));
    }

    #[test]
    fn the_next_window_is_read_once_asked_for_or_after_the_work() {
        use std::sync::Mutex;
        use std::time::{Duration, Instant};
        let read = Mutex::new(Vec::new());
        let was_read = |k: usize| read.lock().unwrap().contains(&k);
        let result: Result<(), String> = for_each_prefetched(
            4,
            |k| {
                read.lock().unwrap().push(k);
                Ok(Some(k))
            },
            |k, _, read_next| {
                // Windows 0 and 1 ask for the next read; 2 does not, so 3 waits for it to end.
                std::thread::sleep(Duration::from_millis(20));
                assert!(
                    !was_read(k + 1),
                    "window {} was read before it was asked for",
                    k + 1
                );
                if k < 2 {
                    read_next();
                    let asked = Instant::now();
                    while !was_read(k + 1) {
                        assert!(asked.elapsed() < Duration::from_secs(10), "never read");
                        std::thread::yield_now();
                    }
                }
                Ok(())
            },
        );
        assert_eq!(result, Ok(()));
        assert_eq!(*read.lock().unwrap(), [0, 1, 2, 3]);
    }

    #[test]
    fn windows_made_and_taken_in_steps_are_taken_in_order_in_at_most_two_items() {
        let (mut taken, mut made) = (Vec::new(), 0);
        let result: Result<(), String> = for_each_prefetched_in_steps(
            6,
            |k| Ok(Some(k * 10)),
            |k, v, item: &mut Vec<usize>| {
                // A new item is empty; a reused one holds an earlier window, already taken.
                assert!(item.is_empty() || item[0] < k, "{item:?} for {k}");
                made += usize::from(item.capacity() == 0);
                item.clear();
                item.extend([k, v]);
                Ok(())
            },
            |k, item| {
                taken.push((k, item.clone()));
                Ok(())
            },
        );
        assert_eq!(result, Ok(()));
        let expected: Vec<(usize, Vec<usize>)> = (0..6).map(|k| (k, vec![k, k * 10])).collect();
        assert_eq!(taken, expected);
        assert!((1..=2).contains(&made), "{made} items made for 6 windows");
        // An error of any step is returned, and the others stop.
        for failing in 0..3 {
            let (mut loads, mut makes, mut takes) = (0, 0, 0);
            let fails = |step: usize, k: usize| failing == step && k == 4;
            let result: Result<(), String> = for_each_prefetched_in_steps(
                100,
                |k| {
                    loads += 1;
                    if fails(0, k) {
                        Err(format!("load {k}"))
                    } else {
                        Ok(Some(k))
                    }
                },
                |k, _, _: &mut ()| {
                    makes += 1;
                    if fails(1, k) {
                        Err(format!("make {k}"))
                    } else {
                        Ok(())
                    }
                },
                |k, _| {
                    takes += 1;
                    if fails(2, k) {
                        Err(format!("take {k}"))
                    } else {
                        Ok(())
                    }
                },
            );
            let step = ["load", "make", "take"][failing];
            assert_eq!(result, Err(format!("{step} 4")));
            // Each step is at most two windows ahead of the one after it.
            assert!(
                loads <= 7 && makes <= 6 && takes <= 5,
                "{step}: {loads} {makes} {takes}"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn differences_name_each_changed_leaf() {
        let a = json!({"model": {"settings": {"case": "case1", "seed": 0}, "name": "simulated"}, "frames": [0, 1]});
        let b = json!({"model": {"settings": {"case": "case2", "seed": 0}, "name": "simulated"}, "frames": [0, 1, 2]});
        assert_eq!(
            differences(&a, &b),
            vec![
                "frames: [0,1] → [0,1,2]".to_string(),
                "model.settings.case: \"case1\" → \"case2\"".to_string()
            ]
        );
        assert!(differences(&a, &a).is_empty());
    }
}
