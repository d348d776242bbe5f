//! Temporary files: every file pathlog writes (a log, its spill file, an index, an EXR) is
//! made under a temporary name in its final folder and renamed when complete, so nothing
//! incomplete ever appears under a final name.
//!
//! One mechanism for all of them:
//!
//! - **Names.** `<name>.<kind>-<pid>-<n>` next to the final file `<name>` (`kind` is `tmp`
//!   for a file that will be renamed, `spill` for the log writer's spill file). `n` starts
//!   at 0 and the file is created with `create_new`: a name that is taken — a temporary of
//!   another writer of this process, or a stale one left by a crashed run that had the same
//!   pid (pid 1 in a container, low pids repeat) — is skipped for the next `n`, and never
//!   removed (it may belong to a live process in another container sharing the folder).
//!   When the name would be longer than [`NAME_MAX`] bytes, the final name is cut to fit
//!   and marked with `~`: `<cut name>~.<kind>-<pid>-<n>`, still in the same folder.
//! - **A registry.** Each [`Temporary`] is registered, process-wide, from its creation until
//!   it is renamed ([`Temporary::persist`]) or removed ([`Temporary::remove`], or dropped).
//!   A signal handler that exits the process calls [`remove_all`] first: every registered
//!   file is removed, and until the process exits no thread can create or rename one (a
//!   rename that has happened is complete: the file under the final name is whole).
//!
//! Leftovers of a crash (a kill -9, a power cut) are only ever files named as above; they
//! can be deleted by hand when no pathlog process is writing in their folder.

use std::collections::BTreeMap;
use std::ffi::{OsStr, OsString};
use std::fs::{self, File, OpenOptions};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, PoisonError};

/// The longest file name, in bytes, that common file systems accept (`NAME_MAX` on Linux
/// and macOS; 255 UTF-16 units on Windows, which 255 bytes never exceed).
pub const NAME_MAX: usize = 255;

/// How many names `create` tries before giving up (each taken name is one `open`).
const MAX_ATTEMPTS: u32 = 1000;

/// The temporaries alive in this process.
struct Registry {
    /// Set by [`remove_all`]: no temporary may be created or renamed any more.
    closed: bool,
    next_id: u64,
    live: BTreeMap<u64, PathBuf>,
}

static REGISTRY: Mutex<Registry> = Mutex::new(Registry {
    closed: false,
    next_id: 0,
    live: BTreeMap::new(),
});

/// The registry, locked. A panic never leaves it inconsistent (every update is one
/// operation on the map), so a poisoned lock is taken as it is.
fn registry() -> MutexGuard<'static, Registry> {
    REGISTRY.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The error of an operation refused because [`remove_all`] has run.
fn exiting(path: &Path) -> io::Error {
    io::Error::new(
        io::ErrorKind::Interrupted,
        format!(
            "the process is exiting (interrupted); {} was removed",
            path.display()
        ),
    )
}

/// `name` cut to at most `max` bytes (at a character boundary when it is Unicode).
fn truncated(name: &OsStr, max: usize) -> OsString {
    if let Some(s) = name.to_str() {
        let mut end = max.min(s.len());
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        return OsString::from(&s[..end]);
    }
    #[cfg(unix)]
    {
        use std::os::unix::ffi::OsStrExt;
        let b = name.as_bytes();
        OsStr::from_bytes(&b[..max.min(b.len())]).to_os_string()
    }
    #[cfg(not(unix))]
    {
        truncated(OsStr::new(&*name.to_string_lossy()), max)
    }
}

/// The file name of the `n`-th candidate temporary of kind `kind` for the final file name
/// `name` in process `pid`: `<name>.<kind>-<pid>-<n>`, or, when that is longer than
/// [`NAME_MAX`] bytes, `<name cut to fit>~.<kind>-<pid>-<n>`.
pub fn temporary_name(name: &OsStr, kind: &str, pid: u32, n: u32) -> OsString {
    let suffix = format!(".{kind}-{pid}-{n}");
    let mut out = if name.len() + suffix.len() <= NAME_MAX {
        name.to_os_string()
    } else {
        let mut cut = truncated(name, NAME_MAX.saturating_sub(suffix.len() + 1));
        cut.push("~");
        cut
    };
    out.push(suffix);
    out
}

/// A file under a temporary name, registered until it is renamed or removed. Dropping it
/// removes the file.
#[derive(Debug)]
pub struct Temporary {
    path: PathBuf,
    id: u64,
    /// Still registered (neither renamed nor removed).
    live: bool,
}

impl Temporary {
    /// Creates a new temporary file of kind `kind` (`tmp`, `spill`) for the final file
    /// `target`, in `target`'s folder (see the [module documentation](self) for the name),
    /// opened with `options` (`create_new` is added).
    ///
    /// # Errors
    /// The error of the first attempt that failed other than by the name being taken,
    /// naming the temporary file; `AlreadyExists` if `MAX_ATTEMPTS` (1000) names are all
    /// taken; `InvalidInput` if `target` has no file name; `Interrupted` once [`remove_all`]
    /// ran.
    pub fn create(
        target: &Path,
        kind: &str,
        options: &OpenOptions,
    ) -> io::Result<(Temporary, File)> {
        Self::create_in_process(target, kind, options, std::process::id())
    }

    fn create_in_process(
        target: &Path,
        kind: &str,
        options: &OpenOptions,
        pid: u32,
    ) -> io::Result<(Temporary, File)> {
        let Some(name) = target.file_name() else {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("{} has no file name", target.display()),
            ));
        };
        let mut options = options.clone();
        options.create_new(true);
        for n in 0..MAX_ATTEMPTS {
            let path = target.with_file_name(temporary_name(name, kind, pid, n));
            // Created and registered under the lock: `remove_all` sees every file there is.
            let mut reg = registry();
            if reg.closed {
                return Err(exiting(&path));
            }
            match options.open(&path) {
                Ok(file) => {
                    let id = reg.next_id;
                    reg.next_id += 1;
                    reg.live.insert(id, path.clone());
                    return Ok((
                        Temporary {
                            path,
                            id,
                            live: true,
                        },
                        file,
                    ));
                }
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
                Err(e) => {
                    return Err(io::Error::new(
                        e.kind(),
                        format!("cannot create the temporary file {}: {e}", path.display()),
                    ));
                }
            }
        }
        Err(io::Error::new(
            io::ErrorKind::AlreadyExists,
            format!(
                "cannot create a temporary file: the names {} … {} are all taken (stale \
                 files of crashed runs? delete them if no pathlog process is writing there)",
                target
                    .with_file_name(temporary_name(name, kind, pid, 0))
                    .display(),
                target
                    .with_file_name(temporary_name(name, kind, pid, MAX_ATTEMPTS - 1))
                    .display()
            ),
        ))
    }

    /// Where the temporary file is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Renames the file to `target` (replacing any file there), then makes the rename
    /// durable where the platform can (an fsync of the folder). The file's own data must
    /// have been synced by the caller. On an error the temporary file is removed.
    ///
    /// # Errors
    /// The rename's error; `Interrupted` once [`remove_all`] ran.
    pub fn persist(mut self, target: &Path) -> io::Result<()> {
        {
            let mut reg = registry();
            if reg.closed {
                self.live = false;
                return Err(exiting(&self.path));
            }
            if let Err(e) = fs::rename(&self.path, target) {
                drop(reg);
                let _ = self.remove();
                return Err(e);
            }
            reg.live.remove(&self.id);
            self.live = false;
        }
        if let Some(dir) = target.parent() {
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            // Not possible on every platform (e.g. Windows).
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }

    /// Removes the file now (an open handle keeps reading it where the platform allows).
    /// Where it cannot be removed yet (an open file on Windows), it stays registered and
    /// dropping tries again.
    ///
    /// # Errors
    /// The removal's error other than the file being gone already.
    pub fn remove(&mut self) -> io::Result<()> {
        if !self.live {
            return Ok(());
        }
        let mut reg = registry();
        match fs::remove_file(&self.path) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
            _ => {}
        }
        reg.live.remove(&self.id);
        self.live = false;
        Ok(())
    }
}

impl Drop for Temporary {
    fn drop(&mut self) {
        let _ = self.remove();
    }
}

/// Keeps the registry closed and locked: no temporary can be created, renamed or removed
/// while it lives. Returned by [`remove_all`], to be held until the process exits.
#[must_use = "hold it until the process exits"]
pub struct Closed {
    _held: MutexGuard<'static, Registry>,
}

/// Removes every registered temporary file of this process and closes the registry: from
/// now on creating or renaming a temporary fails (`Interrupted`). For a signal handler that
/// then exits the process: while the returned guard lives, other threads that touch a
/// temporary wait, so none can rename one after this or leave a new one behind.
pub fn remove_all() -> Closed {
    let mut reg = registry();
    reg.closed = true;
    for path in std::mem::take(&mut reg.live).into_values() {
        let _ = fs::remove_file(path);
    }
    Closed { _held: reg }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("pathlog-tempfile-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    fn names(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn short_names_get_the_suffix_long_ones_are_cut_to_fit() {
        let n = temporary_name(OsStr::new("a.exr"), "tmp", 42, 7);
        assert_eq!(n, "a.exr.tmp-42-7");
        let long = "x".repeat(250);
        let n = temporary_name(OsStr::new(&long), "spill", u32::MAX, 999);
        let s = n.to_str().unwrap();
        assert_eq!(s.len(), NAME_MAX, "{s}");
        assert!(s.ends_with("~.spill-4294967295-999"), "{s}");
        assert!(s.starts_with(&"x".repeat(200)), "{s}");
        // Exactly at the limit: not cut.
        let fits = "y".repeat(NAME_MAX - ".tmp-1-0".len());
        assert_eq!(
            temporary_name(OsStr::new(&fits), "tmp", 1, 0).len(),
            NAME_MAX
        );
        assert!(
            !temporary_name(OsStr::new(&fits), "tmp", 1, 0)
                .to_str()
                .unwrap()
                .contains('~')
        );
        // Cut at a character boundary: 2-byte characters.
        let wide = "é".repeat(130);
        let n = temporary_name(OsStr::new(&wide), "tmp", 12345, 0);
        let s = n.to_str().expect("still UTF-8");
        assert!(s.len() <= NAME_MAX && s.ends_with("~.tmp-12345-0"), "{s}");
    }

    #[test]
    fn a_taken_name_is_skipped_and_left_alone_and_persist_renames() {
        let d = scratch("taken");
        let target = d.join("out.exr");
        let pid = 4_000_000_000;
        let stale = d.join(temporary_name(OsStr::new("out.exr"), "tmp", pid, 0));
        fs::write(&stale, b"stale").unwrap();
        let (t, file) =
            Temporary::create_in_process(&target, "tmp", OpenOptions::new().write(true), pid)
                .unwrap();
        assert_eq!(
            t.path(),
            d.join(temporary_name(OsStr::new("out.exr"), "tmp", pid, 1))
        );
        use std::io::Write;
        (&file).write_all(b"new").unwrap();
        drop(file);
        t.persist(&target).unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"new");
        assert_eq!(
            fs::read(&stale).unwrap(),
            b"stale",
            "the stale file is untouched"
        );
        assert_eq!(names(&d).len(), 2, "{:?}", names(&d));
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn drop_and_remove_delete_the_file_and_a_missing_folder_is_named() {
        let d = scratch("drop");
        let target = d.join("x.pidx");
        let (t, _f) = Temporary::create(&target, "tmp", OpenOptions::new().write(true)).unwrap();
        let p = t.path().to_path_buf();
        assert!(p.exists());
        drop(t);
        assert!(!p.exists());
        let (mut t, f) =
            Temporary::create(&target, "spill", OpenOptions::new().write(true)).unwrap();
        t.remove().unwrap();
        assert!(names(&d).is_empty(), "{:?}", names(&d));
        drop(f);
        drop(t);
        let missing = d.join("no-such-folder").join("a.exr");
        let e = Temporary::create(&missing, "tmp", OpenOptions::new().write(true)).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::NotFound);
        assert!(
            e.to_string().contains("no-such-folder") && e.to_string().contains("a.exr.tmp-"),
            "{e}"
        );
        // A failed rename removes the temporary.
        let (t, _f) = Temporary::create(&target, "tmp", OpenOptions::new().write(true)).unwrap();
        let p = t.path().to_path_buf();
        assert!(t.persist(&missing).is_err());
        assert!(!p.exists());
        let _ = fs::remove_dir_all(&d);
    }
}
