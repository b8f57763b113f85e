//! Tags on a lab's records, and the search over them.

use async_trait::async_trait;

use super::{Reach, StoreResult};
use crate::domain::{ProjectId, Tag, UserName};

/// The kinds of record a tag goes on, as their table and audit entity are named.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tagged {
    Project,
    Subject,
    Session,
    Asset,
}

impl Tagged {
    pub const ALL: [Tagged; 4] = [Self::Project, Self::Subject, Self::Session, Self::Asset];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Project => "project",
            Self::Subject => "subject",
            Self::Session => "session",
            Self::Asset => "asset",
        }
    }

    pub fn parse(raw: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.as_str() == raw)
    }
}

/// What a search asks for: text in the record's name, label, description or file name, and tags it carries.
#[derive(Debug, Clone, Default)]
pub struct SearchQuery {
    pub text: Option<String>,
    /// Every one of these.
    pub tags: Vec<Tag>,
    pub entity: Option<Tagged>,
    pub project: Option<ProjectId>,
    pub limit: u32,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Found {
    pub entity: Tagged,
    pub id: String,
    pub project_id: ProjectId,
    /// The name, label or file name.
    pub title: String,
    pub tags: Vec<Tag>,
    pub created_at: i64,
}

#[async_trait]
pub trait TagStore: Send + Sync {
    /// Puts the tag on the record (once: again is no change), recorded in the audit log; the record's
    /// project is returned.
    async fn add_tag(&self, entity: Tagged, id: &str, tag: &Tag, by: &UserName) -> StoreResult<()>;
    async fn remove_tag(
        &self,
        entity: Tagged,
        id: &str,
        tag: &Tag,
        by: &UserName,
    ) -> StoreResult<()>;
    async fn tags_of(&self, entity: Tagged, id: &str) -> StoreResult<Vec<Tag>>;
    /// Records of the projects within `reach` that match, newest first.
    async fn search(&self, query: &SearchQuery, reach: &Reach) -> StoreResult<Vec<Found>>;
}
