//! Accounts: adding people, checking a log-in with back-off, and issuing API tokens. Passwords are hashed
//! with argon2id (its default, OWASP-recommended parameters); session and API tokens are 256 random bits,
//! shown once and stored as their SHA-256.

use argon2::password_hash::rand_core::{OsRng, RngCore};
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use argon2::Argon2;
use base64::Engine;
use sha2::Digest;

use crate::domain::{Invalid, ProjectId, UserName};
use crate::store::accounts::{AccountStore, ApiToken, NewApiToken, NewUser, User};
use crate::store::StoreError;

/// Shortest password accepted: NIST SP 800-63B's floor for passwords a person chooses is 8; carina asks a
/// little more of accounts that guard patients' data.
pub const MIN_PASSWORD_CHARS: usize = 10;
/// Consecutive failures allowed before each further attempt waits.
pub const FREE_FAILURES: i64 = 5;
/// Longest wait after repeated failures.
pub const MAX_LOCK_MS: i64 = 15 * 60 * 1000;
/// API tokens carry this prefix, so that a leaked one is recognisable (and scannable) as carina's.
pub const TOKEN_PREFIX: &str = "carina_";

#[derive(Debug, thiserror::Error)]
pub enum AccountError {
    #[error(transparent)]
    Invalid(#[from] Invalid),
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A wrong name or a wrong password: which one is not said.
    #[error("the name or the password is wrong")]
    LoginFailed,
    /// Too many failures in a row: the next attempt is not checked before `retry_after_ms`.
    #[error("too many failed log-ins for this name; try again in {} s", (retry_after_ms + 999) / 1000)]
    LockedOut { retry_after_ms: i64 },
    #[error("cannot hash the password: {0}")]
    Hashing(String),
}

pub fn hash_password(password: &str) -> Result<String, AccountError> {
    let salt = SaltString::generate(&mut OsRng);
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| AccountError::Hashing(e.to_string()))
}

fn password_matches(hash: &str, password: &str) -> bool {
    PasswordHash::new(hash)
        .map(|parsed| {
            Argon2::default()
                .verify_password(password.as_bytes(), &parsed)
                .is_ok()
        })
        .unwrap_or(false)
}

/// A hash no password matches, checked for unknown names so that a wrong name takes as long as a wrong
/// password and names cannot be told apart by timing.
fn decoy_hash() -> &'static str {
    static DECOY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    DECOY.get_or_init(|| hash_password(&random_text()).unwrap_or_default())
}

/// 256 random bits as URL-safe text.
pub fn random_text() -> String {
    let mut bytes = [0u8; 32];
    OsRng.fill_bytes(&mut bytes);
    base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(bytes)
}

/// How a token is kept: its SHA-256, hex.
pub fn digest(secret: &str) -> String {
    hex::encode(sha2::Sha256::digest(secret.as_bytes()))
}

pub fn checked_password(password: &str) -> Result<(), Invalid> {
    if password.chars().count() < MIN_PASSWORD_CHARS {
        return Err(Invalid::new(
            "password",
            format!("must have at least {MIN_PASSWORD_CHARS} characters"),
        ));
    }
    if password.chars().count() > 1024 {
        return Err(Invalid::new(
            "password",
            "must have at most 1024 characters",
        ));
    }
    Ok(())
}

pub async fn add_user(
    store: &dyn AccountStore,
    name: &str,
    password: &str,
    is_admin: bool,
    by: &UserName,
) -> Result<User, AccountError> {
    let name = UserName::parse(name)?;
    if name == UserName::anonymous() {
        return Err(Invalid::new("name", "\"anonymous\" names no one and cannot be a user").into());
    }
    checked_password(password)?;
    let password_hash = hash_password(password)?;
    Ok(store
        .create_user(NewUser {
            name,
            password_hash,
            is_admin,
            created_by: by.clone(),
        })
        .await?)
}

/// How long the next attempt waits after `failures` consecutive failures: nothing for the first few, then
/// doubling from 30 s up to 15 minutes. Doubling keeps a guesser to a few hundred tries a day per name
/// without locking a person out for long over typos.
pub fn lock_after(failures: i64) -> Option<i64> {
    let over = failures - FREE_FAILURES;
    (over >= 0).then(|| (30_000i64 << over.min(20)).min(MAX_LOCK_MS))
}

/// A started log-in: the cookie's secret (shown to this client only) and the CSRF token the pages send back.
pub struct Started {
    pub user: User,
    pub session_secret: String,
    pub csrf_token: String,
    pub expires_at: i64,
}

pub async fn log_in(
    store: &dyn AccountStore,
    name: &str,
    password: &str,
    now: i64,
    session_ms: i64,
) -> Result<Started, AccountError> {
    let found = match UserName::parse(name) {
        Ok(name) => store.credentials(&name).await?,
        Err(_) => None,
    };
    let Some(credentials) = found else {
        // Spend the same time as a real check.
        let _ = password_matches(decoy_hash(), password);
        return Err(AccountError::LoginFailed);
    };
    if let Some(until) = credentials.locked_until.filter(|until| *until > now) {
        return Err(AccountError::LockedOut {
            retry_after_ms: until - now,
        });
    }
    let hash = credentials.password_hash.clone();
    let offered = password.to_owned();
    let matches = tokio::task::spawn_blocking(move || password_matches(&hash, &offered))
        .await
        .unwrap_or(false);
    let user = credentials.user;
    if !matches {
        let lock = lock_after(credentials.failed_logins + 1).map(|ms| now + ms);
        store.record_failed_login(user.id, lock).await?;
        return Err(AccountError::LoginFailed);
    }
    store.record_login(user.id).await?;
    start_session(store, user, now, session_ms).await
}

/// How long a one-time log-in link works.
pub const TICKET_MS: i64 = 10 * 60 * 1000;

/// A one-time log-in link's secret for the named user, good for [`TICKET_MS`].
pub async fn issue_login_ticket(
    store: &dyn AccountStore,
    user: &UserName,
    now: i64,
) -> Result<String, AccountError> {
    let credentials = store.credentials(user).await?.ok_or_else(|| {
        AccountError::Store(StoreError::NotFound {
            entity: "user",
            id: user.as_str().to_owned(),
        })
    })?;
    let secret = random_text();
    store
        .create_login_ticket(credentials.user.id, &digest(&secret), now + TICKET_MS)
        .await?;
    Ok(secret)
}

/// Logs in with a one-time link's secret; a used, expired or unknown one fails as a wrong password does.
pub async fn log_in_with_ticket(
    store: &dyn AccountStore,
    ticket: &str,
    now: i64,
    session_ms: i64,
) -> Result<Started, AccountError> {
    let user = store
        .redeem_login_ticket(&digest(ticket), now)
        .await?
        .ok_or(AccountError::LoginFailed)?;
    start_session(store, user, now, session_ms).await
}

async fn start_session(
    store: &dyn AccountStore,
    user: User,
    now: i64,
    session_ms: i64,
) -> Result<Started, AccountError> {
    let session_secret = random_text();
    let csrf_token = random_text();
    let expires_at = now + session_ms;
    store
        .start_login_session(user.id, &digest(&session_secret), &csrf_token, expires_at)
        .await?;
    Ok(Started {
        user,
        session_secret,
        csrf_token,
        expires_at,
    })
}

/// Issues an API token for the named user: the secret, shown once, and its record.
pub async fn issue_token(
    store: &dyn AccountStore,
    user: &str,
    token_name: &str,
    can_write: bool,
    projects: Option<Vec<ProjectId>>,
    expires_at: i64,
) -> Result<(String, ApiToken), AccountError> {
    let name = UserName::parse(user)?;
    let credentials = store.credentials(&name).await?.ok_or_else(|| {
        AccountError::Store(StoreError::NotFound {
            entity: "user",
            id: name.as_str().to_owned(),
        })
    })?;
    let token_name = token_name.trim();
    if token_name.is_empty() || token_name.chars().count() > 120 {
        return Err(Invalid::new("name", "a token's name must have 1 to 120 characters").into());
    }
    let secret = format!("{TOKEN_PREFIX}{}", random_text());
    let token = store
        .create_api_token(NewApiToken {
            user_id: credentials.user.id,
            name: token_name.to_owned(),
            token_sha256: digest(&secret),
            can_write,
            projects,
            expires_at,
        })
        .await?;
    Ok((secret, token))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_verify_only_against_their_own_hash() {
        let hash = hash_password("correct horse battery").unwrap();
        assert!(hash.starts_with("$argon2id$"), "{hash}");
        assert!(password_matches(&hash, "correct horse battery"));
        assert!(!password_matches(&hash, "correct horse battery "));
        assert!(!password_matches("not a hash", "x"));
        assert_ne!(
            hash,
            hash_password("correct horse battery").unwrap(),
            "salted"
        );
    }

    #[test]
    fn back_off_starts_after_the_free_failures_and_is_capped() {
        assert_eq!(lock_after(4), None);
        assert_eq!(lock_after(5), Some(30_000));
        assert_eq!(lock_after(6), Some(60_000));
        assert_eq!(lock_after(9), Some(480_000));
        assert_eq!(lock_after(10), Some(MAX_LOCK_MS));
        assert_eq!(lock_after(1_000), Some(MAX_LOCK_MS));
    }

    #[test]
    fn secrets_are_random_and_kept_as_digests() {
        let a = random_text();
        assert_eq!(a.len(), 43);
        assert_ne!(a, random_text());
        assert_eq!(digest(&a).len(), 64);
        assert_eq!(digest(&a), digest(&a));
    }
}
