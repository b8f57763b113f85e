//! Projects, subjects, sessions and assets.

use async_trait::async_trait;

use super::audit;
use super::rows::{
    asset_row, audit_row, project_row, session_row, subject_row, ASSET_COLUMNS, AUDIT_COLUMNS,
    PROJECT_COLUMNS, SESSION_COLUMNS, SUBJECT_COLUMNS,
};
use super::*;

#[async_trait]
impl MetadataStore for SqlStore {
    async fn ping(&self) -> StoreResult<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    async fn create_project(&self, new: NewProject) -> StoreResult<Project> {
        let now = self.clock.now_ms();
        let project = Project {
            id: ProjectId::generate(),
            name: new.name,
            description: new.description,
            created_at: now,
            updated_at: now,
            version: 1,
            created_by: new.created_by.clone(),
            updated_by: new.created_by,
        };
        let mut tx = self.begin_write().await?;
        sqlx::query(
            "INSERT INTO projects (id, name, description, created_at, updated_at, created_by, updated_by)
             VALUES ($1, $2, $3, $4, $4, $5, $5)",
        )
        .bind(project.id.to_string())
        .bind(project.name.as_str().to_owned())
        .bind(project.description.as_str().to_owned())
        .bind(now)
        .bind(project.created_by.as_str().to_owned())
        .execute(&mut *tx)
        .await
        .map_err(|e| {
            unique_conflict(e, || {
                format!("a project named {:?} already exists", project.name.as_str())
            })
        })?;
        if let Some(owner) = new.owner {
            sqlx::query(
                "INSERT INTO memberships (project_id, user_id, role, granted_at, granted_by)
                 VALUES ($1, $2, 'owner', $3, $4)",
            )
            .bind(project.id.to_string())
            .bind(owner.to_string())
            .bind(now)
            .bind(project.created_by.as_str().to_owned())
            .execute(&mut *tx)
            .await?;
        }
        let change = created(&project.created_by, "project", &project, Some(project.id));
        audit::record(&mut tx, now, change).await?;
        tx.commit().await?;
        Ok(project)
    }

    async fn update_project(
        &self,
        id: ProjectId,
        patch: ProjectPatch,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<Project> {
        let current = self.get_project(id).await?;
        Self::check_version("project", &id, current.version, expected)?;
        let name = patch.name.unwrap_or_else(|| current.name.clone());
        let description = patch
            .description
            .unwrap_or_else(|| current.description.clone());
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(
            "UPDATE projects SET name = $1, description = $2, updated_at = $3, updated_by = $4,
             version = version + 1 WHERE id = $5 AND version = $6",
        )
        .bind(name.as_str().to_owned())
        .bind(description.as_str().to_owned())
        .bind(now)
        .bind(by.as_str().to_owned())
        .bind(id.to_string())
        .bind(current.version)
        .execute(&mut *tx)
        .await
        .map_err(|e| {
            unique_conflict(e, || {
                format!("a project named {:?} already exists", name.as_str())
            })
        })?;
        let sql = format!("SELECT {PROJECT_COLUMNS} FROM projects WHERE id = $1");
        let read = Reread {
            sql: &sql,
            row: project_row,
        };
        self.finish_update(
            tx,
            done,
            ("projects", "project"),
            &id,
            expected,
            read,
            by,
            &current,
            Some(id),
            now,
        )
        .await
    }

    async fn delete_project(
        &self,
        id: ProjectId,
        cascade: bool,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<()> {
        let current = self.get_project(id).await?;
        Self::check_version("project", &id, current.version, expected)?;
        let children = self.rows_of("subjects", "project_id", id).await?;
        if children > 0 && !cascade {
            return Err(StoreError::Conflict(format!(
                "project {id} still has {children} subject(s); delete them first or pass cascade=true"
            )));
        }
        let change = deleted(by, "project", &current, cascade, Some(id));
        self.delete_guarded(
            "projects",
            "project",
            &id,
            current.version,
            expected,
            change,
        )
        .await
    }

    async fn create_subject(&self, new: NewSubject) -> StoreResult<Subject> {
        self.get_project(new.project_id).await?;
        let now = self.clock.now_ms();
        let subject = Subject {
            id: SubjectId::generate(),
            project_id: new.project_id,
            label: new.label,
            description: new.description,
            created_at: now,
            updated_at: now,
            version: 1,
            created_by: new.created_by.clone(),
            updated_by: new.created_by,
        };
        let mut tx = self.begin_write().await?;
        sqlx::query(
            "INSERT INTO subjects (id, project_id, label, description, created_at, updated_at, created_by,
                                   updated_by)
             VALUES ($1, $2, $3, $4, $5, $5, $6, $6)",
        )
        .bind(subject.id.to_string())
        .bind(subject.project_id.to_string())
        .bind(subject.label.as_str().to_owned())
        .bind(subject.description.as_str().to_owned())
        .bind(now)
        .bind(subject.created_by.as_str().to_owned())
        .execute(&mut *tx)
        .await
        .map_err(|e| match &e {
            _ if is_unique_violation(&e) => StoreError::Conflict(format!(
                "the project already has a subject labelled {:?}",
                subject.label.as_str()
            )),
            sqlx::Error::Database(db) if db.is_foreign_key_violation() => {
                not_found("project", new.project_id)
            }
            _ => e.into(),
        })?;
        let change = created(
            &subject.created_by,
            "subject",
            &subject,
            Some(subject.project_id),
        );
        audit::record(&mut tx, now, change).await?;
        tx.commit().await?;
        Ok(subject)
    }

    async fn update_subject(
        &self,
        id: SubjectId,
        patch: SubjectPatch,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<Subject> {
        let current = self.get_subject(id).await?;
        Self::check_version("subject", &id, current.version, expected)?;
        let label = patch.label.unwrap_or_else(|| current.label.clone());
        let description = patch
            .description
            .unwrap_or_else(|| current.description.clone());
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(
            "UPDATE subjects SET label = $1, description = $2, updated_at = $3, updated_by = $4,
             version = version + 1 WHERE id = $5 AND version = $6",
        )
        .bind(label.as_str().to_owned())
        .bind(description.as_str().to_owned())
        .bind(now)
        .bind(by.as_str().to_owned())
        .bind(id.to_string())
        .bind(current.version)
        .execute(&mut *tx)
        .await
        .map_err(|e| {
            unique_conflict(e, || {
                format!(
                    "the project already has a subject labelled {:?}",
                    label.as_str()
                )
            })
        })?;
        let sql = format!("SELECT {SUBJECT_COLUMNS} FROM subjects WHERE id = $1");
        let read = Reread {
            sql: &sql,
            row: subject_row,
        };
        let project = Some(current.project_id);
        self.finish_update(
            tx,
            done,
            ("subjects", "subject"),
            &id,
            expected,
            read,
            by,
            &current,
            project,
            now,
        )
        .await
    }

    async fn delete_subject(
        &self,
        id: SubjectId,
        cascade: bool,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<()> {
        let current = self.get_subject(id).await?;
        Self::check_version("subject", &id, current.version, expected)?;
        let children = self.rows_of("sessions", "subject_id", id).await?;
        if children > 0 && !cascade {
            return Err(StoreError::Conflict(format!(
                "subject {id} still has {children} session(s); delete them first or pass cascade=true"
            )));
        }
        let change = deleted(by, "subject", &current, cascade, Some(current.project_id));
        self.delete_guarded(
            "subjects",
            "subject",
            &id,
            current.version,
            expected,
            change,
        )
        .await
    }

    async fn create_session(&self, new: NewSession) -> StoreResult<Session> {
        let subject = self.get_subject(new.subject_id).await?;
        let id = SessionId::generate();
        let now = self.clock.now_ms();
        let label = new.label.as_str().to_owned();
        let mut tx = self.begin_write().await?;
        sqlx::query(
            "INSERT INTO sessions (id, subject_id, label, acquired_on, description, created_at, updated_at,
                                   created_by, updated_by)
             VALUES ($1, $2, $3, $4, $5, $6, $6, $7, $7)",
        )
        .bind(id.to_string())
        .bind(new.subject_id.to_string())
        .bind(label.clone())
        .bind(new.acquired_on.map(|d| d.to_string()))
        .bind(new.description.as_str().to_owned())
        .bind(now)
        .bind(new.created_by.as_str().to_owned())
        .execute(&mut *tx)
        .await
        .map_err(|e| match &e {
            _ if is_unique_violation(&e) => {
                StoreError::Conflict(format!("the subject already has a session labelled {label:?}"))
            }
            sqlx::Error::Database(db) if db.is_foreign_key_violation() => {
                not_found("subject", new.subject_id)
            }
            _ => e.into(),
        })?;
        let session = session_row(&fetch_in(&mut tx, &session_by_id(), "session", &id).await?)?;
        let change = created(
            &new.created_by,
            "session",
            &session,
            Some(subject.project_id),
        );
        audit::record(&mut tx, now, change).await?;
        tx.commit().await?;
        Ok(session)
    }

    async fn update_session(
        &self,
        id: SessionId,
        patch: SessionPatch,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<Session> {
        let current = self.get_session(id).await?;
        Self::check_version("session", &id, current.version, expected)?;
        let label = patch.label.unwrap_or_else(|| current.label.clone());
        let acquired_on = patch.acquired_on.unwrap_or(current.acquired_on);
        let description = patch
            .description
            .unwrap_or_else(|| current.description.clone());
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(
            "UPDATE sessions SET label = $1, acquired_on = $2, description = $3, updated_at = $4,
             updated_by = $5, version = version + 1 WHERE id = $6 AND version = $7",
        )
        .bind(label.as_str().to_owned())
        .bind(acquired_on.map(|d| d.to_string()))
        .bind(description.as_str().to_owned())
        .bind(now)
        .bind(by.as_str().to_owned())
        .bind(id.to_string())
        .bind(current.version)
        .execute(&mut *tx)
        .await
        .map_err(|e| {
            unique_conflict(e, || {
                format!(
                    "the subject already has a session labelled {:?}",
                    label.as_str()
                )
            })
        })?;
        let sql = session_by_id();
        let read = Reread {
            sql: &sql,
            row: session_row,
        };
        let project = Some(current.project_id);
        self.finish_update(
            tx,
            done,
            ("sessions", "session"),
            &id,
            expected,
            read,
            by,
            &current,
            project,
            now,
        )
        .await
    }

    async fn delete_session(
        &self,
        id: SessionId,
        cascade: bool,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<()> {
        let current = self.get_session(id).await?;
        Self::check_version("session", &id, current.version, expected)?;
        let assets = self.rows_of("assets", "session_id", id).await?;
        let jobs = self.rows_of("jobs", "session_id", id).await?;
        if assets + jobs > 0 && !cascade {
            return Err(StoreError::Conflict(format!(
                "session {id} still has {assets} asset(s) and {jobs} job(s); delete them first or pass cascade=true"
            )));
        }
        let change = deleted(by, "session", &current, cascade, Some(current.project_id));
        self.delete_guarded(
            "sessions",
            "session",
            &id,
            current.version,
            expected,
            change,
        )
        .await
    }

    async fn insert_asset(&self, new: NewAsset) -> StoreResult<Asset> {
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        insert_asset_row(&mut tx, &new, None, now).await?;
        let asset = asset_row(&fetch_in(&mut tx, &asset_by_id(), "asset", &new.id).await?)?;
        let project = project_of_session(&mut tx, asset.session_id).await?;
        let change = created(&new.created_by, "asset", &asset, project);
        audit::record(&mut tx, now, change).await?;
        tx.commit().await?;
        Ok(asset)
    }

    async fn list_projects(&self, reach: &Reach, page: &Page) -> StoreResult<Vec<Project>> {
        let within = reach_clause(reach, "id", 3);
        let sql = format!(
            "SELECT {PROJECT_COLUMNS} FROM projects WHERE id > $1{within} ORDER BY id LIMIT $2"
        );
        let mut query = sqlx::query(&sql)
            .bind(page.after.clone().unwrap_or_default())
            .bind(limit(page));
        for id in reach_ids(reach) {
            query = query.bind(id);
        }
        query
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(project_row)
            .collect()
    }

    async fn project_of(&self, record: InProject) -> StoreResult<Option<ProjectId>> {
        const OF_SESSION: &str =
            "JOIN sessions s ON s.id = r.session_id JOIN subjects b ON b.id = s.subject_id";
        let (sql, id) = match record {
            InProject::Project(id) => ("SELECT id FROM projects WHERE id = $1".to_owned(), id.to_string()),
            InProject::Subject(id) => (
                "SELECT project_id FROM subjects WHERE id = $1".to_owned(),
                id.to_string(),
            ),
            InProject::Session(id) => (
                "SELECT b.project_id FROM sessions s JOIN subjects b ON b.id = s.subject_id WHERE s.id = $1"
                    .to_owned(),
                id.to_string(),
            ),
            InProject::Asset(id) => (
                format!("SELECT b.project_id FROM assets r {OF_SESSION} WHERE r.id = $1"),
                id.to_string(),
            ),
            InProject::Job(id) => (
                format!("SELECT b.project_id FROM jobs r {OF_SESSION} WHERE r.id = $1"),
                id.to_string(),
            ),
        };
        let mut project: Option<String> = sqlx::query_scalar(&sql)
            .bind(id.clone())
            .fetch_optional(&self.pool)
            .await?;
        if project.is_none() {
            // A deleted record's history stays readable to the project it was in.
            project = sqlx::query_scalar(
                "SELECT project_id FROM audit_log WHERE entity_id = $1 AND project_id IS NOT NULL
                 ORDER BY at DESC LIMIT 1",
            )
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        }
        project
            .map(|p| ProjectId::parse(&p).map_err(|e| StoreError::Corrupt(e.to_string())))
            .transpose()
    }

    async fn get_project(&self, id: ProjectId) -> StoreResult<Project> {
        let sql = format!("SELECT {PROJECT_COLUMNS} FROM projects WHERE id = $1");
        let row = self.fetch_by_id(&sql, "project", id).await?;
        project_row(&row)
    }

    async fn list_subjects(&self, project: ProjectId, page: &Page) -> StoreResult<Vec<Subject>> {
        self.get_project(project).await?;
        let sql = format!(
            "SELECT {SUBJECT_COLUMNS} FROM subjects WHERE project_id = $1 AND id > $2 ORDER BY id LIMIT $3"
        );
        sqlx::query(&sql)
            .bind(project.to_string())
            .bind(page.after.clone().unwrap_or_default())
            .bind(limit(page))
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(subject_row)
            .collect()
    }

    async fn get_subject(&self, id: SubjectId) -> StoreResult<Subject> {
        let sql = format!("SELECT {SUBJECT_COLUMNS} FROM subjects WHERE id = $1");
        let row = self.fetch_by_id(&sql, "subject", id).await?;
        subject_row(&row)
    }

    async fn list_sessions(&self, subject: SubjectId, page: &Page) -> StoreResult<Vec<Session>> {
        self.get_subject(subject).await?;
        let sql = format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s JOIN subjects sub ON sub.id = s.subject_id
             WHERE s.subject_id = $1 AND s.id > $2 ORDER BY s.id LIMIT $3"
        );
        sqlx::query(&sql)
            .bind(subject.to_string())
            .bind(page.after.clone().unwrap_or_default())
            .bind(limit(page))
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(session_row)
            .collect()
    }

    async fn get_session(&self, id: SessionId) -> StoreResult<Session> {
        let sql = format!(
            "SELECT {SESSION_COLUMNS} FROM sessions s JOIN subjects sub ON sub.id = s.subject_id WHERE s.id = $1"
        );
        let row = self.fetch_by_id(&sql, "session", id).await?;
        session_row(&row)
    }

    async fn list_assets(
        &self,
        session: SessionId,
        kind: Option<AssetKind>,
        page: &Page,
    ) -> StoreResult<Vec<Asset>> {
        self.get_session(session).await?;
        let after = page.after.clone().unwrap_or_default();
        let rows = match kind {
            Some(kind) => {
                let sql = format!(
                    "SELECT {ASSET_COLUMNS} FROM assets WHERE session_id = $1 AND kind = $2 AND id > $3
                       AND deleted_at IS NULL
                     ORDER BY id LIMIT $4"
                );
                sqlx::query(&sql)
                    .bind(session.to_string())
                    .bind(kind.as_str())
                    .bind(after)
                    .bind(limit(page))
                    .fetch_all(&self.pool)
                    .await?
            }
            None => {
                let sql = format!(
                    "SELECT {ASSET_COLUMNS} FROM assets WHERE session_id = $1 AND id > $2 AND deleted_at IS NULL
                     ORDER BY id LIMIT $3"
                );
                sqlx::query(&sql)
                    .bind(session.to_string())
                    .bind(after)
                    .bind(limit(page))
                    .fetch_all(&self.pool)
                    .await?
            }
        };
        rows.iter().map(asset_row).collect()
    }

    async fn get_asset(&self, id: AssetId) -> StoreResult<Asset> {
        let sql =
            format!("SELECT {ASSET_COLUMNS}, deleted_at, deleted_by FROM assets WHERE id = $1");
        let row = self.fetch_by_id(&sql, "asset", id).await?;
        let deleted_at: Option<i64> = row.try_get("deleted_at")?;
        if let Some(at) = deleted_at {
            let by: Option<String> = row.try_get("deleted_by")?;
            return Err(StoreError::Deleted {
                entity: "asset",
                id: id.to_string(),
                by: by.unwrap_or_default(),
                at: time_text(at),
            });
        }
        asset_row(&row)
    }

    async fn update_asset_metadata(
        &self,
        id: AssetId,
        metadata: serde_json::Value,
        expected: Option<i64>,
        by: &UserName,
    ) -> StoreResult<Asset> {
        let current = self.get_asset(id).await?;
        Self::check_version("asset", &id, current.version, expected)?;
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        let done = sqlx::query(
            "UPDATE assets SET metadata = $1, updated_by = $2, version = version + 1
             WHERE id = $3 AND version = $4 AND deleted_at IS NULL",
        )
        .bind(metadata.to_string())
        .bind(by.as_str().to_owned())
        .bind(id.to_string())
        .bind(current.version)
        .execute(&mut *tx)
        .await?;
        let project = project_of_session(&mut tx, current.session_id).await?;
        let sql = asset_by_id();
        let read = Reread {
            sql: &sql,
            row: asset_row,
        };
        self.finish_update(
            tx,
            done,
            ("assets", "asset"),
            &id,
            expected,
            read,
            by,
            &current,
            project,
            now,
        )
        .await
    }

    async fn delete_asset(
        &self,
        id: AssetId,
        by: &UserName,
        expected: Option<i64>,
    ) -> StoreResult<()> {
        let current = self.get_asset(id).await?;
        let mut tx = self.begin_write().await?;
        let found: Option<(Option<i64>, i64)> =
            sqlx::query_as("SELECT deleted_at, version FROM assets WHERE id = $1")
                .bind(id.to_string())
                .fetch_optional(&mut *tx)
                .await?;
        match found {
            None | Some((Some(_), _)) => return Err(not_found("asset", id)),
            Some((None, version)) => Self::check_version("asset", &id, version, expected)?,
        }
        let users: Vec<(String, String)> = sqlx::query_as(
            "SELECT j.id, j.state FROM jobs j JOIN job_inputs i ON i.job_id = j.id
             WHERE i.asset_id = $1 ORDER BY j.id",
        )
        .bind(id.to_string())
        .fetch_all(&mut *tx)
        .await?;
        let waiting: Vec<&str> = users
            .iter()
            .filter(|(_, state)| state == "queued" || state == "running")
            .map(|(job, _)| job.as_str())
            .collect();
        if !waiting.is_empty() {
            return Err(StoreError::InUse(format!(
                "asset {id} is an input of {} job(s) not yet finished ({}); cancel them or wait for them to end",
                waiting.len(),
                listed(&waiting)
            )));
        }
        let now = self.clock.now_ms();
        let action = if users.is_empty() {
            sqlx::query("DELETE FROM assets WHERE id = $1")
                .bind(id.to_string())
                .execute(&mut *tx)
                .await?;
            "delete"
        } else {
            sqlx::query("UPDATE assets SET deleted_at = $1, deleted_by = $2 WHERE id = $3")
                .bind(now)
                .bind(by.as_str().to_owned())
                .bind(id.to_string())
                .execute(&mut *tx)
                .await?;
            "tombstone"
        };
        let project = project_of_session(&mut tx, current.session_id).await?;
        let change = audit::Change {
            by,
            action,
            entity: "asset",
            entity_id: id.to_string(),
            project_id: project.map(|p| p.to_string()),
            before: audit::snapshot(&current),
            after: None,
        };
        audit::record(&mut tx, now, change).await?;
        tx.commit().await?;
        Ok(())
    }

    async fn audit_log(&self, filter: &AuditFilter, page: &Page) -> StoreResult<Vec<AuditEntry>> {
        let (mut conditions, mut binds) = match filter {
            AuditFilter::Project(project) => (vec!["project_id = $1"], vec![project.to_string()]),
            AuditFilter::Entity(id) => (vec!["entity_id = $1"], vec![id.clone()]),
            AuditFilter::All => (Vec::new(), Vec::new()),
        };
        // Newest first: a page continues below its cursor.
        let after;
        if let Some(cursor) = &page.after {
            binds.push(cursor.clone());
            after = format!("id < ${}", binds.len());
            conditions.push(&after);
        }
        let within = if conditions.is_empty() {
            String::new()
        } else {
            format!("WHERE {}", conditions.join(" AND "))
        };
        let sql = format!(
            "SELECT {AUDIT_COLUMNS} FROM audit_log {within} ORDER BY id DESC LIMIT ${}",
            binds.len() + 1
        );
        let mut query = sqlx::query(&sql);
        for bind in binds {
            query = query.bind(bind);
        }
        let rows = query.bind(limit(page)).fetch_all(&self.pool).await?;
        rows.iter().map(audit_row).collect()
    }

    async fn blob_is_referenced(&self, sha256: &Sha256) -> StoreResult<bool> {
        Ok(self
            .count(
                "SELECT (SELECT COUNT(*) FROM assets WHERE sha256 = $1 AND deleted_at IS NULL)
                      + (SELECT COUNT(*) FROM asset_originals o JOIN assets a ON a.id = o.asset_id
                          WHERE o.sha256 = $1 AND a.deleted_at IS NULL)
                      + (SELECT COUNT(*) FROM dataset_version_blobs WHERE sha256 = $1)",
                sha256.as_str(),
            )
            .await?
            > 0)
    }

    async fn storage_used(&self, project: ProjectId, user: &UserName) -> StoreResult<(u64, u64)> {
        let in_project: i64 = sqlx::query_scalar(
            "SELECT CAST(COALESCE(SUM(a.size_bytes), 0) AS BIGINT) FROM assets a JOIN sessions s ON s.id = a.session_id
             JOIN subjects b ON b.id = s.subject_id WHERE b.project_id = $1 AND a.deleted_at IS NULL
             AND a.produced_by_job IS NULL",
        )
        .bind(project.to_string())
        .fetch_one(&self.pool)
        .await?;
        let by_user: i64 = sqlx::query_scalar(
            "SELECT CAST(COALESCE(SUM(size_bytes), 0) AS BIGINT) FROM assets WHERE created_by = $1 AND deleted_at IS NULL",
        )
        .bind(user.as_str().to_owned())
        .fetch_one(&self.pool)
        .await?;
        Ok((in_project.max(0) as u64, by_user.max(0) as u64))
    }

    async fn project_key(&self, project: ProjectId, fresh: &str) -> StoreResult<String> {
        sqlx::query(
            "INSERT INTO project_keys (project_id, deidentification, created_at) VALUES ($1, $2, $3)
             ON CONFLICT (project_id) DO NOTHING",
        )
        .bind(project.to_string())
        .bind(fresh.to_owned())
        .bind(self.clock.now_ms())
        .execute(&self.writer)
        .await
        .map_err(parent_missing("project", project))?;
        Ok(
            sqlx::query("SELECT deidentification FROM project_keys WHERE project_id = $1")
                .bind(project.to_string())
                .fetch_one(&self.pool)
                .await?
                .try_get(0)?,
        )
    }

    async fn asset_original(&self, asset: AssetId) -> StoreResult<Option<OriginalFile>> {
        let row = sqlx::query(
            "SELECT sha256, size_bytes, file_name FROM asset_originals WHERE asset_id = $1",
        )
        .bind(asset.to_string())
        .fetch_optional(&self.pool)
        .await?;
        row.map(|row| {
            let sha256: String = row.try_get(0)?;
            let size: i64 = row.try_get(1)?;
            Ok(OriginalFile {
                blob: StoredBlob {
                    sha256: Sha256::parse(&sha256)
                        .map_err(|e| StoreError::Corrupt(format!("asset_originals.sha256: {e}")))?,
                    size: size as u64,
                },
                file_name: row.try_get(2)?,
            })
        })
        .transpose()
    }
}

/// A few ids for a message, and how many more there are.
fn listed(ids: &[&str]) -> String {
    const SHOWN: usize = 5;
    let mut text = ids[..ids.len().min(SHOWN)].join(", ");
    if ids.len() > SHOWN {
        text.push_str(&format!(" and {} more", ids.len() - SHOWN));
    }
    text
}

/// A stored time (Unix milliseconds) as RFC 3339, for messages.
fn time_text(ms: i64) -> String {
    chrono::DateTime::<chrono::Utc>::from_timestamp_millis(ms)
        .map(|t| t.to_rfc3339_opts(chrono::SecondsFormat::Secs, true))
        .unwrap_or_else(|| ms.to_string())
}

fn session_by_id() -> String {
    format!(
        "SELECT {SESSION_COLUMNS} FROM sessions s JOIN subjects sub ON sub.id = s.subject_id WHERE s.id = $1"
    )
}

fn asset_by_id() -> String {
    format!("SELECT {ASSET_COLUMNS} FROM assets WHERE id = $1")
}

/// The one row `sql` selects by `$1 = id`, read inside a transaction.
async fn fetch_in(
    conn: &mut sqlx::AnyConnection,
    sql: &str,
    entity: &'static str,
    id: &(dyn std::fmt::Display + Sync),
) -> StoreResult<sqlx::any::AnyRow> {
    sqlx::query(sql)
        .bind(id.to_string())
        .fetch_optional(conn)
        .await?
        .ok_or_else(|| not_found(entity, id))
}

async fn project_of_session(
    conn: &mut sqlx::AnyConnection,
    session: SessionId,
) -> StoreResult<Option<ProjectId>> {
    let project: Option<String> = sqlx::query_scalar(
        "SELECT sub.project_id FROM sessions s JOIN subjects sub ON sub.id = s.subject_id WHERE s.id = $1",
    )
    .bind(session.to_string())
    .fetch_optional(conn)
    .await?;
    project
        .map(|p| ProjectId::parse(&p).map_err(|e| StoreError::Corrupt(e.to_string())))
        .transpose()
}

fn created<'a>(
    by: &'a UserName,
    entity: &'static str,
    record: &(impl serde::Serialize + Identified),
    project: Option<ProjectId>,
) -> audit::Change<'a> {
    audit::Change {
        by,
        action: "create",
        entity,
        entity_id: record.id_text(),
        project_id: project.map(|p| p.to_string()),
        before: None,
        after: audit::snapshot(record),
    }
}

fn updated<'a, R: serde::Serialize + Identified>(
    by: &'a UserName,
    entity: &'static str,
    before: &R,
    after: &R,
    project: Option<ProjectId>,
) -> audit::Change<'a> {
    audit::Change {
        by,
        action: "update",
        entity,
        entity_id: after.id_text(),
        project_id: project.map(|p| p.to_string()),
        before: audit::snapshot(before),
        after: audit::snapshot(after),
    }
}

fn deleted<'a>(
    by: &'a UserName,
    entity: &'static str,
    record: &(impl serde::Serialize + Identified),
    cascade: bool,
    project: Option<ProjectId>,
) -> audit::Change<'a> {
    audit::Change {
        by,
        action: if cascade {
            "delete with contents"
        } else {
            "delete"
        },
        entity,
        entity_id: record.id_text(),
        project_id: project.map(|p| p.to_string()),
        before: audit::snapshot(record),
        after: None,
    }
}

/// How to read a record back inside the transaction that changed it.
struct Reread<'a, R> {
    sql: &'a str,
    row: fn(&sqlx::any::AnyRow) -> StoreResult<R>,
}

impl SqlStore {
    /// Ends an edit guarded by `WHERE id = … AND version = …`: if it touched no row, says why (gone, or moved
    /// past `expected`); otherwise reads the record back, logs the change from `before` and commits.
    #[allow(clippy::too_many_arguments)]
    async fn finish_update<R: serde::Serialize + Identified>(
        &self,
        mut tx: sqlx::Transaction<'static, sqlx::Any>,
        done: sqlx::any::AnyQueryResult,
        (table, entity): (&'static str, &'static str),
        id: &(dyn std::fmt::Display + Sync),
        expected: Option<i64>,
        read: Reread<'_, R>,
        by: &UserName,
        before: &R,
        project: Option<ProjectId>,
        now: i64,
    ) -> StoreResult<R> {
        if done.rows_affected() == 0 {
            drop(tx);
            return Err(self.why_unchanged(table, entity, id, expected).await);
        }
        let after = (read.row)(&fetch_in(&mut tx, read.sql, entity, id).await?)?;
        audit::record(&mut tx, now, updated(by, entity, before, &after, project)).await?;
        tx.commit().await?;
        Ok(after)
    }
}

/// A record's id as the log names it.
trait Identified {
    fn id_text(&self) -> String;
}

macro_rules! identified {
    ($($record:ty),*) => {
        $(impl Identified for $record {
            fn id_text(&self) -> String {
                self.id.to_string()
            }
        })*
    };
}
identified!(Project, Subject, Session, Asset);
