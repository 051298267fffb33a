//! Files: reading a procedure file (bounded in size, UTF-8), finding the
//! site limits above it, and `include:` of files of shared subtrees, so
//! that every file a procedure reads is read, and refused, the same way.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::params::Scope;
use super::{LoadOptions, Loader};
use crate::diag::{Diagnostic, Diagnostics, Loc};
use crate::limits::SiteLimits;
use crate::skill::FileParam;
use crate::yaml::{self, Node, Yaml};

/// Largest include depth (a chain of files including files).
const MAX_INCLUDE_DEPTH: usize = 16;

/// A file of shared subtrees: `subtrees:` but no `procedure:` or `tree:`.
pub(super) fn is_library(doc: &Node) -> bool {
    doc.get("subtrees").is_some() && doc.get("procedure").is_none() && doc.get("tree").is_none()
}

/// The site limits given, or config/site.yaml found above the file.
pub(super) fn site_for(path: &Path, opts: &LoadOptions) -> Result<SiteLimits, Diagnostics> {
    if let Some(s) = &opts.site {
        return Ok(s.clone());
    }
    match SiteLimits::find_from(path.parent().unwrap_or(Path::new("."))) {
        Some(p) => SiteLimits::read(&p),
        None => Err(Diagnostics(vec![
            Diagnostic::new(&Loc { file: path.display().to_string().into(), line: 1, col: 1 }, "no site limits found")
                .hint("create config/site.yaml above the procedure, or pass --site FILE"),
        ])),
    }
}

/// A file's text, or why it cannot be one.
pub(super) fn read_text(name: &str, path: &Path) -> Result<String, Diagnostics> {
    let at = Loc { file: name.into(), line: 1, col: 1 };
    let meta =
        std::fs::metadata(path).map_err(|e| Diagnostics(vec![Diagnostic::new(&at, format!("cannot read: {e}"))]))?;
    if meta.len() as usize > yaml::MAX_FILE_BYTES {
        return Err(Diagnostics(vec![
            Diagnostic::new(
                &at,
                format!("file is {} bytes; procedure files are limited to {} bytes", meta.len(), yaml::MAX_FILE_BYTES),
            )
            .hint(
                "split it with `include:` of files under procedures/common/, or check that this is the file you meant",
            ),
        ]));
    }
    let bytes =
        std::fs::read(path).map_err(|e| Diagnostics(vec![Diagnostic::new(&at, format!("cannot read: {e}"))]))?;
    String::from_utf8(bytes)
        .map_err(|_| Diagnostics(vec![Diagnostic::new(&at, "file is not UTF-8 text").hint("save it as UTF-8 YAML")]))
}

/// Largest file a skill may read through a file parameter (a model of a few
/// MB; a few hundred MB is not a file a procedure should name).
const MAX_DATA_FILE_BYTES: u64 = 512 << 20;

/// A file a skill reads ([`crate::skill::ParamKind::File`]): where it is and
/// what it held when the procedure loaded.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DataFile {
    /// The skill and parameter that name it (`segment_vessel.model`).
    pub param: String,
    /// As written in the procedure.
    pub written: String,
    /// Resolved: relative to the file that names it.
    pub path: PathBuf,
    /// Lower-case hex sha256 of its bytes.
    pub sha256: String,
}

/// Lower-case hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The path with links resolved, so that one file reached two ways is one file.
pub(super) fn canonical(p: &Path) -> PathBuf {
    p.canonicalize().unwrap_or_else(|_| p.to_path_buf())
}

/// The bytes of a file a skill reads, or why not: a file, and not above
/// [`MAX_DATA_FILE_BYTES`].
fn read_data_file(path: &Path) -> Result<Vec<u8>, String> {
    match std::fs::metadata(path) {
        Ok(m) if !m.is_file() => Err("it is not a file".to_string()),
        Ok(m) if m.len() > MAX_DATA_FILE_BYTES => {
            Err(format!("it is {} bytes, above the {} MB a file parameter may be", m.len(), MAX_DATA_FILE_BYTES >> 20))
        }
        Ok(_) => std::fs::read(path).map_err(|e| e.to_string()),
        Err(e) => Err(e.to_string()),
    }
}

impl<W> Loader<'_, W> {
    /// The file parameter `param` of `skill` written as `written` at `v`:
    /// resolved relative to the file that names it (a `--set` override:
    /// relative to the current directory), read once and hashed, and
    /// recorded in [`Loader::data_files`]. The file as read, `Some(None)`
    /// when none is named (empty), or `None` when it cannot be read
    /// (reported).
    pub(super) fn data_file(
        &mut self,
        skill: &str,
        param: &str,
        written: &str,
        v: &Node,
        scope: &Scope,
    ) -> Option<Option<FileParam>> {
        if written.is_empty() {
            return Some(None);
        }
        // Where the path was written: the node, or the `$param` it names
        // (a `--set` override has no file: the current directory).
        let at = match v.as_str().and_then(|s| s.strip_prefix('$')).and_then(|name| scope.get(name.trim())) {
            Some(binding) => &binding.loc,
            None => &v.loc,
        };
        let base = if at.line == 0 { Path::new(".") } else { Path::new(&*at.file).parent().unwrap_or(Path::new(".")) };
        let path = base.join(written);
        let read = match self.read_files.iter().find(|f| f.path == path) {
            Some(f) => f.clone(),
            None => match read_data_file(&path) {
                Ok(bytes) => {
                    let f = FileParam { path: path.clone(), bytes: bytes.into() };
                    self.read_files.push(f.clone());
                    f
                }
                Err(e) => {
                    let shown = path.display();
                    self.value_err(v, scope, format!("'{param}' of '{skill}': cannot read {shown}: {e}")).hint =
                        Some(format!("the path is relative to {}", base.display()));
                    return None;
                }
            },
        };
        let file = DataFile {
            param: format!("{skill}.{param}"),
            written: written.to_string(),
            path,
            sha256: sha256_hex(&read.bytes),
        };
        if !self.data_files.contains(&file) {
            self.data_files.push(file);
        }
        Some(Some(read))
    }

    /// Read the files `inc` names (relative to `from`) and their subtrees;
    /// `chain` is the files including this one, for cycles.
    pub(super) fn includes(&mut self, from: &Path, inc: &Node, chain: &mut Vec<PathBuf>, depth: usize) {
        let items: Vec<&Node> = match &inc.value {
            Yaml::Seq(s) => s.iter().collect(),
            Yaml::Str(_) => vec![inc],
            _ => {
                self.err(&inc.loc, "`include:` is a list of files").hint =
                    Some("include: [common/retract.yaml]".into());
                return;
            }
        };
        for item in items {
            let Some(rel) = item.as_str() else {
                self.err(&item.loc, "an include is a file path");
                continue;
            };
            let path = from.parent().unwrap_or(Path::new(".")).join(rel);
            let canon = canonical(&path);
            if let Some(pos) = chain.iter().position(|p| *p == canon) {
                let cycle: Vec<String> = chain[pos..]
                    .iter()
                    .chain(std::iter::once(&canon))
                    .map(|p| p.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default())
                    .collect();
                self.err(&item.loc, format!("include cycle: {}", cycle.join(" -> "))).hint =
                    Some("an included file must not include, directly or not, the file that includes it".into());
                continue;
            }
            if self.files.iter().any(|f| canonical(f) == canon) {
                continue; // already included through another path
            }
            if depth >= MAX_INCLUDE_DEPTH {
                self.err(&item.loc, "includes nested too deeply");
                continue;
            }
            let name = path.display().to_string();
            let text = match read_text(&name, &path) {
                Ok(t) => t,
                Err(d) => {
                    let msg = d.0.first().map(|d| d.message.clone()).unwrap_or_default();
                    self.err(&item.loc, format!("cannot include '{rel}': {msg}"));
                    continue;
                }
            };
            self.files.push(path.clone());
            let fname: Arc<str> = name.into();
            let doc = match yaml::parse(&fname, &text) {
                Ok(d) => d,
                Err(d) => {
                    self.diags.push(d);
                    continue;
                }
            };
            let Some(map) = doc.as_map() else {
                self.err(&doc.loc, "an included file is a mapping with `subtrees:`");
                continue;
            };
            for (k, _) in map {
                if k.name != "subtrees" && k.name != "include" {
                    self.err(&k.loc, format!("unknown key '{}' in an included file", k.name)).hint =
                        Some("an included file has `subtrees:` (and may `include:` others)".into());
                }
            }
            chain.push(canon);
            if let Some(inner) = doc.get("include") {
                self.includes(&path, inner, chain, depth + 1);
            }
            chain.pop();
            if let Some(st) = doc.get("subtrees") {
                self.subtree_defs(st, &path);
            }
        }
    }
}
