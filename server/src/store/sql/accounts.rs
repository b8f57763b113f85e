//! Users, log-in sessions and API tokens in SQL.

use async_trait::async_trait;
use sqlx::any::AnyRow;
use sqlx::FromRow;

use super::*;
use crate::domain::{TokenId, UserId};
use crate::store::accounts::{
    AccountStore, ApiToken, Credentials, LoginSession, NewApiToken, NewUser, User, UserPatch,
};

pub(super) const USER_COLUMNS: &str = "u.id, u.name, u.is_admin, u.created_at, u.created_by";
const TOKEN_COLUMNS: &str =
    "t.id, t.user_id, t.name, t.can_write, t.projects, t.created_at, t.expires_at, t.revoked_at";

#[derive(FromRow)]
struct UserRow {
    id: String,
    name: String,
    is_admin: i64,
    created_at: i64,
    created_by: String,
}

fn corrupt(e: impl std::fmt::Display) -> StoreError {
    StoreError::Corrupt(e.to_string())
}

pub(super) fn user_row(row: &AnyRow) -> StoreResult<User> {
    let r = UserRow::from_row(row)?;
    Ok(User {
        id: UserId::parse(&r.id).map_err(corrupt)?,
        name: UserName::parse(&r.name).map_err(corrupt)?,
        is_admin: r.is_admin != 0,
        created_at: r.created_at,
        created_by: UserName::parse(&r.created_by).map_err(corrupt)?,
    })
}

#[derive(FromRow)]
struct TokenRow {
    id: String,
    user_id: String,
    name: String,
    can_write: i64,
    projects: Option<String>,
    created_at: i64,
    expires_at: i64,
    revoked_at: Option<i64>,
}

fn token_row(row: &AnyRow) -> StoreResult<ApiToken> {
    let r = TokenRow::from_row(row)?;
    let projects = r
        .projects
        .map(|text| {
            let ids: Vec<String> = serde_json::from_str(&text).map_err(corrupt)?;
            ids.iter()
                .map(|id| ProjectId::parse(id).map_err(corrupt))
                .collect::<StoreResult<Vec<_>>>()
        })
        .transpose()?;
    Ok(ApiToken {
        id: TokenId::parse(&r.id).map_err(corrupt)?,
        user_id: UserId::parse(&r.user_id).map_err(corrupt)?,
        name: r.name,
        can_write: r.can_write != 0,
        projects,
        created_at: r.created_at,
        expires_at: r.expires_at,
        revoked_at: r.revoked_at,
    })
}

/// A change to someone's account as the audit log keeps it: never a password or its hash, only that one was set.
fn account_change<'a>(
    by: &'a UserName,
    action: &'static str,
    before: Option<&User>,
    user: &User,
    password_changed: bool,
) -> audit::Change<'a> {
    let snapshot =
        |u: &User| serde_json::json!({ "name": u.name.as_str(), "is_admin": u.is_admin });
    let mut after = snapshot(user);
    if password_changed {
        after["password_changed"] = serde_json::Value::Bool(true);
    }
    audit::Change {
        by,
        action,
        entity: "user",
        entity_id: user.id.to_string(),
        project_id: None,
        before: before.map(snapshot),
        after: Some(after),
    }
}

#[async_trait]
impl AccountStore for SqlStore {
    async fn create_user(&self, new: NewUser) -> StoreResult<User> {
        let user = User {
            id: UserId::generate(),
            name: new.name,
            is_admin: new.is_admin,
            created_at: self.clock.now_ms(),
            created_by: new.created_by,
        };
        let mut tx = self.begin_write().await?;
        sqlx::query(
            "INSERT INTO users (id, name, password_hash, is_admin, created_at, created_by)
             VALUES ($1, $2, $3, $4, $5, $6)",
        )
        .bind(user.id.to_string())
        .bind(user.name.as_str().to_owned())
        .bind(new.password_hash)
        .bind(i64::from(user.is_admin))
        .bind(user.created_at)
        .bind(user.created_by.as_str().to_owned())
        .execute(&mut *tx)
        .await
        .map_err(|e| {
            unique_conflict(e, || {
                format!("a user named {:?} already exists", user.name.as_str())
            })
        })?;
        let change = account_change(&user.created_by, "create", None, &user, false);
        audit::record(&mut tx, user.created_at, change).await?;
        tx.commit().await?;
        Ok(user)
    }

    async fn credentials(&self, name: &UserName) -> StoreResult<Option<Credentials>> {
        let sql = format!(
            "SELECT {USER_COLUMNS}, u.password_hash, u.failed_logins, u.locked_until
             FROM users u WHERE u.name = $1"
        );
        let Some(row) = sqlx::query(&sql)
            .bind(name.as_str().to_owned())
            .fetch_optional(&self.pool)
            .await?
        else {
            return Ok(None);
        };
        Ok(Some(Credentials {
            user: user_row(&row)?,
            password_hash: row.try_get("password_hash")?,
            failed_logins: row.try_get("failed_logins")?,
            locked_until: row.try_get("locked_until")?,
        }))
    }

    async fn list_users(&self) -> StoreResult<Vec<User>> {
        let sql = format!("SELECT {USER_COLUMNS} FROM users u ORDER BY u.name");
        sqlx::query(&sql)
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(user_row)
            .collect()
    }

    async fn get_user(&self, id: UserId) -> StoreResult<User> {
        let sql = format!("SELECT {USER_COLUMNS} FROM users u WHERE u.id = $1");
        user_row(&self.fetch_by_id(&sql, "user", id).await?)
    }

    async fn update_user(&self, id: UserId, patch: UserPatch, by: &UserName) -> StoreResult<User> {
        let before = self.get_user(id).await?;
        let password_changed = patch.password_hash.is_some();
        let mut tx = self.begin_write().await?;
        if let Some(is_admin) = patch.is_admin {
            let done = sqlx::query("UPDATE users SET is_admin = $1 WHERE id = $2")
                .bind(i64::from(is_admin))
                .bind(id.to_string())
                .execute(&mut *tx)
                .await?;
            one_row(done, "user", id)?;
            let admins: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM users WHERE is_admin = 1")
                .fetch_one(&mut *tx)
                .await?;
            if admins == 0 {
                return Err(StoreError::Conflict(
                    "carina keeps at least one administrator: make someone else one first".into(),
                ));
            }
        }
        if let Some(hash) = patch.password_hash {
            let done = sqlx::query(
                "UPDATE users SET password_hash = $1, failed_logins = 0, locked_until = NULL
                 WHERE id = $2",
            )
            .bind(hash)
            .bind(id.to_string())
            .execute(&mut *tx)
            .await?;
            one_row(done, "user", id)?;
            // Whoever knew the old password is logged out with it.
            sqlx::query("DELETE FROM login_sessions WHERE user_id = $1")
                .bind(id.to_string())
                .execute(&mut *tx)
                .await?;
        }
        let sql = format!("SELECT {USER_COLUMNS} FROM users u WHERE u.id = $1");
        let row = sqlx::query(&sql)
            .bind(id.to_string())
            .fetch_one(&mut *tx)
            .await?;
        let after = user_row(&row)?;
        let change = account_change(by, "update", Some(&before), &after, password_changed);
        audit::record(&mut tx, self.clock.now_ms(), change).await?;
        tx.commit().await?;
        Ok(after)
    }

    async fn record_failed_login(&self, id: UserId, locked_until: Option<i64>) -> StoreResult<()> {
        sqlx::query(
            "UPDATE users SET failed_logins = failed_logins + 1, locked_until = $1 WHERE id = $2",
        )
        .bind(locked_until)
        .bind(id.to_string())
        .execute(&self.writer)
        .await?;
        Ok(())
    }

    async fn record_login(&self, id: UserId) -> StoreResult<()> {
        sqlx::query("UPDATE users SET failed_logins = 0, locked_until = NULL WHERE id = $1")
            .bind(id.to_string())
            .execute(&self.writer)
            .await?;
        Ok(())
    }

    async fn start_login_session(
        &self,
        user: UserId,
        token_sha256: &str,
        csrf_token: &str,
        expires_at: i64,
    ) -> StoreResult<()> {
        let now = self.clock.now_ms();
        // Expired sessions go as new ones begin, so the table holds only live ones.
        sqlx::query("DELETE FROM login_sessions WHERE expires_at <= $1")
            .bind(now)
            .execute(&self.writer)
            .await?;
        sqlx::query(
            "INSERT INTO login_sessions (token_sha256, user_id, csrf_token, created_at, expires_at)
             VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(token_sha256.to_owned())
        .bind(user.to_string())
        .bind(csrf_token.to_owned())
        .bind(now)
        .bind(expires_at)
        .execute(&self.writer)
        .await?;
        Ok(())
    }

    async fn login_session(
        &self,
        token_sha256: &str,
        now: i64,
    ) -> StoreResult<Option<LoginSession>> {
        let sql = format!(
            "SELECT {USER_COLUMNS}, s.csrf_token, s.expires_at FROM login_sessions s
             JOIN users u ON u.id = s.user_id WHERE s.token_sha256 = $1 AND s.expires_at > $2"
        );
        let Some(row) = sqlx::query(&sql)
            .bind(token_sha256.to_owned())
            .bind(now)
            .fetch_optional(&self.pool)
            .await?
        else {
            return Ok(None);
        };
        Ok(Some(LoginSession {
            user: user_row(&row)?,
            csrf_token: row.try_get("csrf_token")?,
            expires_at: row.try_get("expires_at")?,
        }))
    }

    async fn end_login_session(&self, token_sha256: &str) -> StoreResult<()> {
        sqlx::query("DELETE FROM login_sessions WHERE token_sha256 = $1")
            .bind(token_sha256.to_owned())
            .execute(&self.writer)
            .await?;
        Ok(())
    }

    async fn create_login_ticket(
        &self,
        user: UserId,
        token_sha256: &str,
        expires_at: i64,
    ) -> StoreResult<()> {
        sqlx::query(
            "INSERT INTO login_tickets (token_sha256, user_id, created_at, expires_at)
             VALUES ($1, $2, $3, $4)",
        )
        .bind(token_sha256.to_owned())
        .bind(user.to_string())
        .bind(self.clock.now_ms())
        .bind(expires_at)
        .execute(&self.writer)
        .await?;
        Ok(())
    }

    async fn redeem_login_ticket(&self, token_sha256: &str, now: i64) -> StoreResult<Option<User>> {
        // Deleting first makes the ticket single-use even when two requests bring it at once.
        let user: Option<(String, i64)> = sqlx::query_as(
            "DELETE FROM login_tickets WHERE token_sha256 = $1 RETURNING user_id, expires_at",
        )
        .bind(token_sha256.to_owned())
        .fetch_optional(&self.writer)
        .await?;
        match user {
            Some((user, expires_at)) if expires_at > now => Ok(Some(
                self.get_user(UserId::parse(&user).map_err(corrupt)?)
                    .await?,
            )),
            _ => Ok(None),
        }
    }

    async fn create_api_token(&self, new: NewApiToken) -> StoreResult<ApiToken> {
        let token = ApiToken {
            id: TokenId::generate(),
            user_id: new.user_id,
            name: new.name,
            can_write: new.can_write,
            projects: new.projects,
            created_at: self.clock.now_ms(),
            expires_at: new.expires_at,
            revoked_at: None,
        };
        let projects = token.projects.as_ref().map(|ids| {
            serde_json::Value::from(ids.iter().map(|p| p.to_string()).collect::<Vec<_>>())
                .to_string()
        });
        sqlx::query(
            "INSERT INTO api_tokens (id, user_id, name, token_sha256, can_write, projects, created_at,
                                     expires_at)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8)",
        )
        .bind(token.id.to_string())
        .bind(token.user_id.to_string())
        .bind(token.name.clone())
        .bind(new.token_sha256)
        .bind(i64::from(token.can_write))
        .bind(projects)
        .bind(token.created_at)
        .bind(token.expires_at)
        .execute(&self.writer)
        .await
        .map_err(|e| match &e {
            _ if is_unique_violation(&e) => StoreError::Conflict(format!(
                "the user already has a token named {:?}",
                token.name
            )),
            sqlx::Error::Database(db) if db.is_foreign_key_violation() => {
                not_found("user", token.user_id)
            }
            _ => e.into(),
        })?;
        Ok(token)
    }

    async fn api_token(
        &self,
        token_sha256: &str,
        now: i64,
    ) -> StoreResult<Option<(User, ApiToken)>> {
        let sql = format!(
            "SELECT {TOKEN_COLUMNS} FROM api_tokens t
             WHERE t.token_sha256 = $1 AND t.revoked_at IS NULL AND t.expires_at > $2"
        );
        let Some(row) = sqlx::query(&sql)
            .bind(token_sha256.to_owned())
            .bind(now)
            .fetch_optional(&self.pool)
            .await?
        else {
            return Ok(None);
        };
        let token = token_row(&row)?;
        let sql = format!("SELECT {USER_COLUMNS} FROM users u WHERE u.id = $1");
        let user = user_row(&self.fetch_by_id(&sql, "user", token.user_id).await?)?;
        Ok(Some((user, token)))
    }

    async fn list_api_tokens(&self, user: UserId) -> StoreResult<Vec<ApiToken>> {
        let sql =
            format!("SELECT {TOKEN_COLUMNS} FROM api_tokens t WHERE t.user_id = $1 ORDER BY t.id");
        sqlx::query(&sql)
            .bind(user.to_string())
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(token_row)
            .collect()
    }

    async fn revoke_api_token(&self, user: UserId, id: TokenId) -> StoreResult<()> {
        let done = sqlx::query(
            "UPDATE api_tokens SET revoked_at = $1 WHERE id = $2 AND user_id = $3 AND revoked_at IS NULL",
        )
        .bind(self.clock.now_ms())
        .bind(id.to_string())
        .bind(user.to_string())
        .execute(&self.writer)
        .await?;
        one_row(done, "token", id)
    }
}
