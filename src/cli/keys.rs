//! `mrta keys`: the API keys file `mrta serve --keys` reads. It keeps each key's SHA-256 only;
//! the key itself is printed once, when it is made.

use std::io::Write;
use std::path::PathBuf;

use clap::Subcommand;
use mrta_service::auth::{KeyEntry, Keys, KeysFile, check_tenant_name, key_digest, new_key};

use super::{Result, bad, internal};

#[derive(Subcommand)]
pub enum KeysCommand {
    /// Make a key for a tenant and add its hash to the keys file (created when missing). The
    /// key is printed once, as the last line of stdout; keep it, it cannot be shown again. A
    /// running server picks the new key up within a second.
    New {
        /// The tenant the key acts for: 1 to 64 of a-z, 0-9, '-' and '_'. A tenant may have
        /// several keys (one per client, say); all see the same sessions and maps.
        #[arg(long)]
        tenant: String,
        /// The keys file.
        #[arg(long, default_value = "keys.toml")]
        file: PathBuf,
        /// A note for the operator (which client holds the key).
        #[arg(long)]
        label: Option<String>,
    },
    /// List the keys file's entries: tenant, creation time, label, hash prefix (never a key).
    List {
        #[arg(long, default_value = "keys.toml")]
        file: PathBuf,
    },
}

pub fn run(command: KeysCommand) -> Result {
    match command {
        KeysCommand::New { tenant, file, label } => {
            check_tenant_name(&tenant).map_err(|e| bad(format!("--tenant: {e}")))?;
            let mut keys = read(&file)?;
            let key = new_key().map_err(internal)?;
            let created = Some(now_rfc3339());
            keys.key.push(KeyEntry { tenant: tenant.clone(), sha256: key_digest(&key), created, label });
            let text = format!(
                "# mrta API keys (`mrta keys new`): the SHA-256 of each key, never the key.\n{}",
                toml::to_string(&keys).map_err(internal)?
            );
            write_private(&file, &text)?;
            eprintln!("added a key for tenant {tenant} to {} (shown once, below)", file.display());
            let mut out = std::io::stdout().lock();
            writeln!(out, "{key}").map_err(internal)
        }
        KeysCommand::List { file } => {
            for k in read(&file)?.key {
                let created = k.created.as_deref().unwrap_or("-");
                let label = k.label.as_deref().unwrap_or("");
                println!("{}\t{created}\t{}…\t{label}", k.tenant, &k.sha256[..12.min(k.sha256.len())]);
            }
            Ok(())
        }
    }
}

/// The file's entries, checked as the server would; none when it does not exist yet.
fn read(file: &std::path::Path) -> Result<KeysFile> {
    let text = match std::fs::read_to_string(file) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(KeysFile::default()),
        Err(e) => return Err(bad(format!("{}: {e}", file.display()))),
    };
    Keys::parse(&text).map_err(|e| bad(format!("{}: {e}", file.display())))?;
    toml::from_str(&text).map_err(|e| bad(format!("{}: {e}", file.display())))
}

/// Writes the file readable by its owner only, replacing it in one step (a server reading it
/// meanwhile sees the old file or the new one, never half of one).
fn write_private(file: &std::path::Path, text: &str) -> Result {
    let dir = file.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    let cannot = |e: std::io::Error| bad(format!("{}: cannot write: {e}", file.display()));
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(cannot)?;
    tmp.write_all(text.as_bytes()).map_err(cannot)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file().set_permissions(std::fs::Permissions::from_mode(0o600)).map_err(cannot)?;
    }
    tmp.persist(file).map_err(|e| cannot(e.error))?;
    Ok(())
}

/// Now as RFC 3339 UTC, to the second.
fn now_rfc3339() -> String {
    let now = time::OffsetDateTime::now_utc()
        .replace_nanosecond(0)
        .unwrap_or_else(|_| time::OffsetDateTime::now_utc());
    now.format(&time::format_description::well_known::Rfc3339).unwrap_or_default()
}
