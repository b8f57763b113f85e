//! Memberships in SQL. Every change locks the project's row first, so two owners stepping down at once on
//! PostgreSQL cannot both see the other as the owner left behind.

use async_trait::async_trait;

use super::accounts::{user_row, USER_COLUMNS};
use super::*;
use crate::domain::{ProjectRole, UserId};
use crate::store::memberships::{Member, MembershipStore};

fn role_of(text: &str) -> StoreResult<ProjectRole> {
    ProjectRole::parse(text).map_err(|e| StoreError::Corrupt(e.to_string()))
}

fn member_row(project_id: ProjectId, row: &sqlx::any::AnyRow) -> StoreResult<Member> {
    let role: String = row.try_get("role")?;
    let granted_by: String = row.try_get("granted_by")?;
    Ok(Member {
        project_id,
        user: user_row(row)?,
        role: role_of(&role)?,
        granted_at: row.try_get("granted_at")?,
        granted_by: UserName::parse(&granted_by).map_err(|e| StoreError::Corrupt(e.to_string()))?,
    })
}

fn membership_snapshot(user: &UserName, role: ProjectRole) -> Option<serde_json::Value> {
    Some(serde_json::json!({ "user": user.as_str(), "role": role.as_str() }))
}

impl SqlStore {
    async fn member_in(
        conn: &mut sqlx::AnyConnection,
        project: ProjectId,
        user: UserId,
    ) -> StoreResult<Option<Member>> {
        let sql = format!(
            "SELECT {USER_COLUMNS}, m.role, m.granted_at, m.granted_by FROM memberships m
             JOIN users u ON u.id = m.user_id WHERE m.project_id = $1 AND m.user_id = $2"
        );
        sqlx::query(&sql)
            .bind(project.to_string())
            .bind(user.to_string())
            .fetch_optional(conn)
            .await?
            .map(|row| member_row(project, &row))
            .transpose()
    }

    /// Locks the project's row for the rest of the transaction, or says the project does not exist.
    async fn lock_project(conn: &mut sqlx::AnyConnection, project: ProjectId) -> StoreResult<()> {
        let done = sqlx::query("UPDATE projects SET version = version WHERE id = $1")
            .bind(project.to_string())
            .execute(conn)
            .await?;
        one_row(done, "project", project)
    }

    async fn owners(conn: &mut sqlx::AnyConnection, project: ProjectId) -> StoreResult<i64> {
        Ok(sqlx::query_scalar(
            "SELECT COUNT(*) FROM memberships WHERE project_id = $1 AND role = 'owner'",
        )
        .bind(project.to_string())
        .fetch_one(conn)
        .await?)
    }
}

const LAST_OWNER: &str =
    "a project keeps at least one owner: make someone else owner before this one steps down";

#[async_trait]
impl MembershipStore for SqlStore {
    async fn role_in(&self, user: UserId, project: ProjectId) -> StoreResult<Option<ProjectRole>> {
        let role: Option<String> = sqlx::query_scalar(
            "SELECT role FROM memberships WHERE user_id = $1 AND project_id = $2",
        )
        .bind(user.to_string())
        .bind(project.to_string())
        .fetch_optional(&self.pool)
        .await?;
        role.as_deref().map(role_of).transpose()
    }

    async fn projects_of(&self, user: UserId) -> StoreResult<Vec<(ProjectId, ProjectRole)>> {
        let rows = sqlx::query("SELECT project_id, role FROM memberships WHERE user_id = $1")
            .bind(user.to_string())
            .fetch_all(&self.pool)
            .await?;
        rows.iter()
            .map(|row| {
                let project: String = row.try_get("project_id")?;
                let role: String = row.try_get("role")?;
                Ok((
                    ProjectId::parse(&project).map_err(|e| StoreError::Corrupt(e.to_string()))?,
                    role_of(&role)?,
                ))
            })
            .collect()
    }

    async fn members(&self, project: ProjectId) -> StoreResult<Vec<Member>> {
        let sql = format!(
            "SELECT {USER_COLUMNS}, m.role, m.granted_at, m.granted_by FROM memberships m
             JOIN users u ON u.id = m.user_id WHERE m.project_id = $1 ORDER BY u.name"
        );
        let rows = sqlx::query(&sql)
            .bind(project.to_string())
            .fetch_all(&self.pool)
            .await?;
        let mut members = rows
            .iter()
            .map(|row| member_row(project, row))
            .collect::<StoreResult<Vec<_>>>()?;
        members.sort_by_key(|m| std::cmp::Reverse(m.role));
        Ok(members)
    }

    async fn set_role(
        &self,
        project: ProjectId,
        user: UserId,
        role: ProjectRole,
        by: &UserName,
    ) -> StoreResult<Member> {
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        Self::lock_project(&mut tx, project).await?;
        let before = Self::member_in(&mut tx, project, user).await?;
        let done = sqlx::query(
            "INSERT INTO memberships (project_id, user_id, role, granted_at, granted_by)
             SELECT $1, u.id, $3, $4, $5 FROM users u WHERE u.id = $2
             ON CONFLICT (project_id, user_id)
             DO UPDATE SET role = excluded.role, granted_at = excluded.granted_at,
                           granted_by = excluded.granted_by",
        )
        .bind(project.to_string())
        .bind(user.to_string())
        .bind(role.as_str())
        .bind(now)
        .bind(by.as_str().to_owned())
        .execute(&mut *tx)
        .await?;
        one_row(done, "user", user)?;
        if Self::owners(&mut tx, project).await? == 0 {
            return Err(StoreError::Conflict(LAST_OWNER.into()));
        }
        let member = Self::member_in(&mut tx, project, user)
            .await?
            .ok_or_else(|| not_found("user", user))?;
        audit::record(
            &mut tx,
            now,
            audit::Change {
                by,
                action: if before.is_some() { "update" } else { "create" },
                entity: "membership",
                entity_id: user.to_string(),
                project_id: Some(project.to_string()),
                before: before
                    .as_ref()
                    .and_then(|m| membership_snapshot(&m.user.name, m.role)),
                after: membership_snapshot(&member.user.name, member.role),
            },
        )
        .await?;
        tx.commit().await?;
        Ok(member)
    }

    async fn remove_member(
        &self,
        project: ProjectId,
        user: UserId,
        by: &UserName,
    ) -> StoreResult<()> {
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        Self::lock_project(&mut tx, project).await?;
        let before = Self::member_in(&mut tx, project, user)
            .await?
            .ok_or_else(|| not_found("member", user))?;
        sqlx::query("DELETE FROM memberships WHERE project_id = $1 AND user_id = $2")
            .bind(project.to_string())
            .bind(user.to_string())
            .execute(&mut *tx)
            .await?;
        if Self::owners(&mut tx, project).await? == 0 {
            return Err(StoreError::Conflict(LAST_OWNER.into()));
        }
        audit::record(
            &mut tx,
            now,
            audit::Change {
                by,
                action: "delete",
                entity: "membership",
                entity_id: user.to_string(),
                project_id: Some(project.to_string()),
                before: membership_snapshot(&before.user.name, before.role),
                after: None,
            },
        )
        .await?;
        tx.commit().await?;
        Ok(())
    }
}
