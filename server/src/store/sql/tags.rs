//! Tags and the search in SQL: the search runs one query per kind of record (each its own columns and joins),
//! filtered by text, tags, project and the caller's reach, and merges them newest first.

use async_trait::async_trait;

use super::*;
use crate::domain::Tag;
use crate::store::tags::{Found, SearchQuery, TagStore, Tagged};

/// A kind's table: how its project is reached, what its title is and what the text is looked for in.
struct Shape {
    from: &'static str,
    id: &'static str,
    project: &'static str,
    title: &'static str,
    created_at: &'static str,
    texts: &'static [&'static str],
    live: &'static str,
}

fn shape(kind: Tagged) -> Shape {
    match kind {
        Tagged::Project => Shape {
            from: "projects p",
            id: "p.id",
            project: "p.id",
            title: "p.name",
            created_at: "p.created_at",
            texts: &["p.name", "p.description"],
            live: "1 = 1",
        },
        Tagged::Subject => Shape {
            from: "subjects b",
            id: "b.id",
            project: "b.project_id",
            title: "b.label",
            created_at: "b.created_at",
            texts: &["b.label", "b.description"],
            live: "1 = 1",
        },
        Tagged::Session => Shape {
            from: "sessions s JOIN subjects b ON b.id = s.subject_id",
            id: "s.id",
            project: "b.project_id",
            title: "s.label",
            created_at: "s.created_at",
            texts: &["s.label", "s.description"],
            live: "1 = 1",
        },
        Tagged::Asset => Shape {
            from: "assets a JOIN sessions s ON s.id = a.session_id JOIN subjects b ON b.id = s.subject_id",
            id: "a.id",
            project: "b.project_id",
            title: "a.file_name",
            created_at: "a.created_at",
            texts: &["a.file_name", "a.kind"],
            live: "a.deleted_at IS NULL",
        },
    }
}

/// `%text%` for LIKE, its own wildcards escaped.
fn pattern(text: &str) -> String {
    let mut out = String::from("%");
    for c in text.to_lowercase().chars() {
        if matches!(c, '%' | '_' | '\\') {
            out.push('\\');
        }
        out.push(c);
    }
    out.push('%');
    out
}

struct Binds(Vec<String>);

impl Binds {
    fn next(&mut self, value: String) -> String {
        self.0.push(value);
        format!("${}", self.0.len())
    }
}

impl SqlStore {
    async fn project_of_tagged(
        &self,
        conn: &mut sqlx::AnyConnection,
        kind: Tagged,
        id: &str,
    ) -> StoreResult<String> {
        let s = shape(kind);
        let sql = format!(
            "SELECT {} FROM {} WHERE {} = $1 AND {}",
            s.project, s.from, s.id, s.live
        );
        let project: Option<String> = sqlx::query_scalar(&sql)
            .bind(id.to_owned())
            .fetch_optional(&mut *conn)
            .await?;
        project.ok_or_else(|| StoreError::NotFound {
            entity: kind.as_str(),
            id: id.to_owned(),
        })
    }

    async fn change_tag(
        &self,
        kind: Tagged,
        id: &str,
        tag: &Tag,
        by: &UserName,
        add: bool,
    ) -> StoreResult<()> {
        let now = self.clock.now_ms();
        let mut tx = self.begin_write().await?;
        let project = self.project_of_tagged(&mut tx, kind, id).await?;
        let changed = if add {
            sqlx::query(
                "INSERT INTO tags (entity, entity_id, tag, project_id, created_by, created_at)
                 VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (entity, entity_id, tag) DO NOTHING",
            )
            .bind(kind.as_str())
            .bind(id.to_owned())
            .bind(tag.as_str().to_owned())
            .bind(project.clone())
            .bind(by.as_str().to_owned())
            .bind(now)
            .execute(&mut *tx)
            .await?
        } else {
            sqlx::query("DELETE FROM tags WHERE entity = $1 AND entity_id = $2 AND tag = $3")
                .bind(kind.as_str())
                .bind(id.to_owned())
                .bind(tag.as_str().to_owned())
                .execute(&mut *tx)
                .await?
        };
        if changed.rows_affected() > 0 {
            audit::record(
                &mut tx,
                now,
                audit::Change {
                    by,
                    action: if add { "tag" } else { "untag" },
                    entity: kind.as_str(),
                    entity_id: id.to_owned(),
                    project_id: Some(project),
                    before: None,
                    after: Some(serde_json::json!({ "tag": tag.as_str() })),
                },
            )
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }
}

#[async_trait]
impl TagStore for SqlStore {
    async fn add_tag(&self, entity: Tagged, id: &str, tag: &Tag, by: &UserName) -> StoreResult<()> {
        self.change_tag(entity, id, tag, by, true).await
    }

    async fn remove_tag(
        &self,
        entity: Tagged,
        id: &str,
        tag: &Tag,
        by: &UserName,
    ) -> StoreResult<()> {
        self.change_tag(entity, id, tag, by, false).await
    }

    async fn tags_of(&self, entity: Tagged, id: &str) -> StoreResult<Vec<Tag>> {
        let rows: Vec<String> = sqlx::query_scalar(
            "SELECT tag FROM tags WHERE entity = $1 AND entity_id = $2 ORDER BY tag",
        )
        .bind(entity.as_str())
        .bind(id.to_owned())
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|t| Tag::parse(t).map_err(|e| StoreError::Corrupt(format!("tag: {e}"))))
            .collect()
    }

    async fn search(&self, query: &SearchQuery, reach: &Reach) -> StoreResult<Vec<Found>> {
        let limit = query.limit.clamp(1, Page::MAX_LIMIT);
        let mut found = Vec::new();
        for kind in Tagged::ALL {
            if query.entity.is_some_and(|e| e != kind) {
                continue;
            }
            let s = shape(kind);
            let mut binds = Binds(Vec::new());
            let mut conditions = vec![s.live.to_owned()];
            if let Some(text) = query.text.as_deref().filter(|t| !t.trim().is_empty()) {
                let like = binds.next(pattern(text.trim()));
                let any: Vec<String> = s
                    .texts
                    .iter()
                    .map(|column| format!("LOWER({column}) LIKE {like} ESCAPE '\\'"))
                    .collect();
                conditions.push(format!("({})", any.join(" OR ")));
            }
            for tag in &query.tags {
                let kind_bind = binds.next(kind.as_str().to_owned());
                let tag_bind = binds.next(tag.as_str().to_owned());
                conditions.push(format!(
                    "EXISTS (SELECT 1 FROM tags t WHERE t.entity = {kind_bind} AND t.entity_id = {} AND t.tag = {tag_bind})",
                    s.id
                ));
            }
            if let Some(project) = query.project {
                let p = binds.next(project.to_string());
                conditions.push(format!("{} = {p}", s.project));
            }
            if let Reach::Only(ids) = reach {
                if ids.is_empty() {
                    return Ok(Vec::new());
                }
                let places: Vec<String> = ids.iter().map(|id| binds.next(id.to_string())).collect();
                conditions.push(format!("{} IN ({})", s.project, places.join(", ")));
            }
            let sql = format!(
                "SELECT {} AS id, {} AS project_id, {} AS title, {} AS created_at FROM {} WHERE {}
                 ORDER BY {} DESC LIMIT {limit}",
                s.id,
                s.project,
                s.title,
                s.created_at,
                s.from,
                conditions.join(" AND "),
                s.created_at
            );
            let mut q = sqlx::query(&sql);
            for b in binds.0 {
                q = q.bind(b);
            }
            for row in q.fetch_all(&self.pool).await? {
                let project: String = row.try_get("project_id")?;
                found.push(Found {
                    entity: kind,
                    id: row.try_get("id")?,
                    project_id: ProjectId::parse(&project)
                        .map_err(|e| StoreError::Corrupt(format!("search: {e}")))?,
                    title: row.try_get("title")?,
                    tags: Vec::new(),
                    created_at: row.try_get("created_at")?,
                });
            }
        }
        found.sort_by(|a, b| b.created_at.cmp(&a.created_at).then(b.id.cmp(&a.id)));
        found.truncate(limit as usize);
        for f in &mut found {
            f.tags = self.tags_of(f.entity, &f.id).await?;
        }
        Ok(found)
    }
}
