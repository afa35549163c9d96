//! Atomic file output: every file is written to a temporary sibling and renamed into place, so an
//! interrupted or failed run never leaves a half-written output behind (DESIGN.md §2). The
//! temporaries are named by the writing process (`.NAME.tmpPID` files, `.NAME.partialPID` scene
//! folders); those of processes no longer running (killed, aborted) are removed by the next run
//! that writes into their folder.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc;

use crate::error::{Error, Result};

/// Writes `path` atomically: `write` fills a buffered temporary file in the same folder, which is
/// flushed, synced and renamed to `path` only if `write` succeeds. Parent folders are created.
pub fn write_file(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    stage(path, write)?.commit()
}

/// A file written whole under its temporary name, not yet in place: [`Staged::commit`] renames it
/// to its path; dropped without that, it is removed. Several outputs that must appear together
/// are staged one by one and committed only when all were made.
#[derive(Debug)]
pub struct Staged {
    temporary: PathBuf,
    path: PathBuf,
    writeback: Option<Writeback>,
}

impl Staged {
    /// The path it will be put at.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its temporary path, where it is written.
    pub fn temporary(&self) -> &Path {
        &self.temporary
    }

    /// Renames the staged file into place.
    pub fn commit(self) -> Result<()> {
        let renamed = fs::rename(&self.temporary, &self.path);
        renamed.map_err(|e| Error::io(&self.path, "cannot write", &e))
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if let Some(writeback) = self.writeback.take() {
            writeback.stop();
        }
        // After a commit the temporary is gone and this does nothing.
        let _ = fs::remove_file(&self.temporary);
    }
}

/// Writes `path`'s bytes to its temporary sibling, flushed and synced, with its parent folders
/// created: the file [`Staged::commit`] puts in place.
pub fn stage(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<Staged> {
    stage_owned(path, |mut file| write(&mut file).map(|()| file))
}

/// [`stage`] for a writer that owns and seeks its file (LAS, whose header is completed last):
/// `write` gets the buffered temporary file and gives it back.
pub fn stage_owned(
    path: &Path,
    write: impl FnOnce(BufWriter<fs::File>) -> std::io::Result<BufWriter<fs::File>>,
) -> Result<Staged> {
    let (mut staged, file) = Staged::create(path)?;
    let file = write(file).map_err(|e| Error::io(path, "cannot write", &e))?;
    staged.seal(file)?;
    Ok(staged)
}

impl Staged {
    /// Creates `path`'s temporary sibling, with its parent folders, for the caller to write
    /// through the file returned (as the output comes, over any length of time) and then
    /// [`Staged::seal`].
    pub fn create(path: &Path) -> Result<(Staged, BufWriter<fs::File>)> {
        let parent = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        fs::create_dir_all(parent).map_err(|e| Error::io(parent, "cannot create folder", &e))?;
        refuse_what_a_rename_would_replace(path)?;
        remove_stale_temporaries_once(parent);
        let mut staged = Staged {
            temporary: temporary_sibling(path),
            path: path.to_path_buf(),
            writeback: None,
        };
        let file =
            fs::File::create(&staged.temporary).map_err(|e| Error::io(path, "cannot write", &e))?;
        staged.writeback = Writeback::start(&file);
        Ok((staged, BufWriter::new(file)))
    }

    /// Flushes and syncs the staged file, written through `file`.
    pub fn seal(&mut self, mut file: BufWriter<fs::File>) -> Result<()> {
        let flushed = file.flush();
        if let Some(writeback) = self.writeback.take() {
            writeback.stop();
        }
        let result = flushed.and_then(|()| file.get_ref().sync_all());
        result.map_err(|e| Error::io(&self.path, "cannot write", &e))
    }
}

/// A thread that writes a staged file's pages to the disk while the file is still being written,
/// whenever it has grown by [`WRITEBACK_BYTES`]: the sync that seals a large output (the map of a
/// long drive) then waits only for its last pages, where it waited for all of them.
#[derive(Debug)]
struct Writeback {
    stop: mpsc::Sender<()>,
    thread: std::thread::JoinHandle<()>,
}

/// How much a staged file grows between two syncs of [`Writeback`].
const WRITEBACK_BYTES: u64 = 32 << 20;

/// How often [`Writeback`] looks at the file's length.
const WRITEBACK_PERIOD: std::time::Duration = std::time::Duration::from_millis(50);

impl Writeback {
    /// The thread for `file`; `None` where it cannot be started (the seal then syncs it all).
    fn start(file: &fs::File) -> Option<Writeback> {
        let file = file.try_clone().ok()?;
        let (stop, stopped) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("writeback".into())
            .spawn(move || {
                let mut synced = 0;
                while let Err(mpsc::RecvTimeoutError::Timeout) =
                    stopped.recv_timeout(WRITEBACK_PERIOD)
                {
                    let Ok(length) = file.metadata().map(|m| m.len()) else {
                        return;
                    };
                    if length >= synced + WRITEBACK_BYTES {
                        if file.sync_data().is_err() {
                            return;
                        }
                        synced = length;
                    }
                }
            })
            .ok()?;
        Some(Writeback { stop, thread })
    }

    /// Stops the thread, waiting for a sync it is making.
    fn stop(self) {
        let _ = self.stop.send(());
        let _ = self.thread.join();
    }
}

/// A file of this process's own in the system's temporary folder (`.NAME.tmpPID`), for output
/// bound for a pipe that cannot be written in one pass (a PLY's vertex count, a LAS header):
/// removed when dropped.
#[derive(Debug)]
pub struct TemporaryFile {
    path: PathBuf,
}

impl TemporaryFile {
    /// Creates `.NAME.tmpPID` in the temporary folder, with a buffered writer to fill it.
    pub fn create(name: &str) -> Result<(TemporaryFile, BufWriter<fs::File>)> {
        let path = temporary_sibling(&std::env::temp_dir().join(name));
        let file = fs::File::create(&path).map_err(|e| Error::io(&path, "cannot create", &e))?;
        Ok((
            TemporaryFile { path },
            BufWriter::with_capacity(1 << 20, file),
        ))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for TemporaryFile {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.path);
    }
}

/// Refuses an output path that is not a file the rename could put in place of: a folder, or a
/// device, pipe or socket (`/dev/stdout`, `/dev/null`, a named pipe), which the rename would
/// replace rather than write to.
fn refuse_what_a_rename_would_replace(path: &Path) -> Result<()> {
    match fs::metadata(path) {
        Ok(found) if found.is_dir() => {
            Err(Error::input(path, "is a folder (expected a file path)"))
        }
        Ok(found) if !found.is_file() => Err(Error::input(
            path,
            "not a regular file but a device, pipe or socket: talo writes each output to a temporary file renamed over its path, which would replace it (expected a file path, or `-` for standard output where the option takes it)",
        )),
        _ => Ok(()),
    }
}

/// Makes `path` a hard link to the file `source`, atomically (a link under a temporary name,
/// renamed into place): the same bytes without copying them. Fails where the file system cannot
/// link the two (another device, no hard links), leaving `path` as it was.
pub fn link_file(source: &Path, path: &Path) -> std::io::Result<()> {
    let parent = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(parent)?;
    remove_stale_temporaries_once(parent);
    let temporary = temporary_sibling(path);
    fs::hard_link(source, &temporary)?;
    fs::rename(&temporary, path).inspect_err(|_| {
        let _ = fs::remove_file(&temporary);
    })
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_file(path, |w| w.write_all(bytes))
}

/// The temporary name this process writes `path` under, `.NAME.tmpPID` beside it (removed by a
/// later run if this process dies).
pub fn temporary_sibling(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}

/// The kinds of temporary name, `.NAME.tmpPID` (a file) and `.NAME.partialPID` (a folder).
const TEMPORARY_KINDS: [&str; 2] = [".tmp", ".partial"];

/// The process id in a temporary's name, `.NAME.tmpPID` or `.NAME.partialPID`; `None` for any
/// other name.
fn temporary_owner(name: &str) -> Option<u32> {
    let rest = name.strip_prefix('.')?;
    TEMPORARY_KINDS.iter().find_map(|kind| {
        let (stem, pid) = rest.rsplit_once(kind)?;
        if stem.is_empty() || pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        pid.parse().ok()
    })
}

/// Whether process `pid` is running. Without `/proc` (not Linux) every process counts as
/// running, so nothing is ever removed there.
fn is_running(pid: u32) -> bool {
    !Path::new("/proc/self").exists() || Path::new("/proc").join(pid.to_string()).exists()
}

/// Removes the temporaries in `dir` (not below it) that processes no longer running left behind,
/// and returns their paths; this process's own and those of running processes are kept. Best
/// effort: what cannot be read or removed is left as it is.
pub fn remove_stale_temporaries(dir: &Path) -> Vec<PathBuf> {
    let own = std::process::id();
    let Ok(entries) = fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for entry in entries.filter_map(|e| e.ok()) {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = temporary_owner(&name) else {
            continue;
        };
        if pid == own || is_running(pid) {
            continue;
        }
        let path = entry.path();
        let gone = match entry.file_type() {
            Ok(kind) if kind.is_dir() => fs::remove_dir_all(&path).is_ok(),
            Ok(_) => fs::remove_file(&path).is_ok(),
            Err(_) => false,
        };
        if gone {
            removed.push(path);
        }
    }
    removed
}

/// [`remove_stale_temporaries`] of `dir` the first time this process writes into it.
fn remove_stale_temporaries_once(dir: &Path) {
    static CLEANED: std::sync::Mutex<Option<std::collections::HashSet<PathBuf>>> =
        std::sync::Mutex::new(None);
    let key = std::path::absolute(dir).unwrap_or_else(|_| dir.to_path_buf());
    let first = match CLEANED.lock() {
        Ok(mut cleaned) => cleaned.get_or_insert_with(Default::default).insert(key),
        Err(_) => false,
    };
    if first {
        remove_stale_temporaries(dir);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pipe_or_a_folder_at_the_output_path_is_refused_and_left_as_it_was() {
        use std::os::unix::fs::FileTypeExt;
        let dir = std::env::temp_dir().join(format!("talo-atomic-special-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(dir.join("folder")).unwrap();
        let pipe = dir.join("pipe");
        let made = std::process::Command::new("mkfifo").arg(&pipe).status();
        assert!(made.is_ok_and(|s| s.success()), "mkfifo {}", pipe.display());
        for (path, expected) in [
            (&pipe, "device, pipe or socket"),
            (&dir.join("folder"), "is a folder"),
        ] {
            let error = write_bytes(path, b"1 2 3\n").unwrap_err();
            assert_eq!(error.exit_code(), 2);
            let message = error.to_string();
            assert!(
                message.contains(&path.display().to_string()) && message.contains(expected),
                "{message}"
            );
        }
        assert!(
            fs::symlink_metadata(&pipe).unwrap().file_type().is_fifo(),
            "the pipe is still a pipe"
        );
        assert!(dir.join("folder").is_dir());
        let names: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 2, "no temporary left: {names:?}");
        write_bytes(&dir.join("file"), b"x").unwrap();
        write_bytes(&dir.join("file"), b"y").unwrap();
        assert_eq!(
            fs::read(dir.join("file")).unwrap(),
            b"y",
            "a file is still replaced"
        );
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_synced_while_it_grows_is_written_whole_and_an_abandoned_one_removed() {
        let dir =
            std::env::temp_dir().join(format!("talo-atomic-writeback-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let path = dir.join("big.bin");
        // Written in steps slower than the writeback's period, so that it syncs on the way.
        let chunk: Vec<u8> = (0..WRITEBACK_BYTES / 2).map(|i| (i % 251) as u8).collect();
        let (mut staged, mut file) = Staged::create(&path).unwrap();
        for _ in 0..3 {
            file.write_all(&chunk).unwrap();
            file.flush().unwrap();
            std::thread::sleep(2 * WRITEBACK_PERIOD);
        }
        staged.seal(file).unwrap();
        staged.commit().unwrap();
        let written = fs::read(&path).unwrap();
        assert_eq!(written.len(), 3 * chunk.len());
        assert!(written.chunks(chunk.len()).all(|c| c == chunk.as_slice()));

        let (staged, mut file) = Staged::create(&dir.join("abandoned.bin")).unwrap();
        file.write_all(&chunk).unwrap();
        file.flush().unwrap();
        let temporary = staged.temporary().to_path_buf();
        assert!(temporary.exists());
        drop(staged);
        assert!(!temporary.exists(), "the temporary goes with its writeback");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn temporary_names_give_their_process() {
        assert_eq!(temporary_owner(".map.ply.tmp123"), Some(123));
        assert_eq!(temporary_owner(".scene.partial7"), Some(7));
        assert_eq!(temporary_owner(".a.tmp.tmp42"), Some(42));
        for other in [
            "map.ply.tmp1",
            ".tmp1",
            ".map.ply.tmp",
            ".map.ply.tmpx1",
            "w00000.npz",
        ] {
            assert_eq!(temporary_owner(other), None, "{other}");
        }
    }

    #[test]
    fn stale_temporaries_go_and_live_ones_stay() {
        let dir = std::env::temp_dir().join(format!("talo-atomic-stale-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let stale_file = dir.join(format!(".map.ply.tmp{dead}"));
        let stale_folder = dir.join(format!(".scene.partial{dead}"));
        let own = dir.join(format!(".map.ply.tmp{}", std::process::id()));
        let output = dir.join("map.ply");
        fs::write(&stale_file, b"half").unwrap();
        fs::create_dir_all(stale_folder.join("images")).unwrap();
        fs::write(&own, b"mine").unwrap();
        fs::write(&output, b"kept").unwrap();
        let mut removed = remove_stale_temporaries(&dir);
        removed.sort();
        assert_eq!(removed, vec![stale_file.clone(), stale_folder.clone()]);
        assert!(own.exists() && output.exists());
        fs::remove_dir_all(&dir).unwrap();
    }
}
