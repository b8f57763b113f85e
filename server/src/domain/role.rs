//! What a person may do in one project. Each role includes the ones below it: an owner curates, a curator
//! reviews, a reviewer views.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::Invalid;

#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "lowercase", try_from = "String", into = "String")]
pub enum ProjectRole {
    /// Reads everything in the project.
    Viewer,
    /// Labels frames and corrects poses (expert review).
    Reviewer,
    /// Changes the data: subjects, sessions, uploads, jobs.
    Curator,
    /// Renames or deletes the project and decides who else is in it.
    Owner,
}

impl ProjectRole {
    pub const ALL: [ProjectRole; 4] = [Self::Viewer, Self::Reviewer, Self::Curator, Self::Owner];

    pub fn parse(raw: &str) -> Result<Self, Invalid> {
        Self::ALL
            .into_iter()
            .find(|role| role.as_str() == raw)
            .ok_or_else(|| Invalid::new("role", "must be one of owner, curator, reviewer, viewer"))
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Viewer => "viewer",
            Self::Reviewer => "reviewer",
            Self::Curator => "curator",
            Self::Owner => "owner",
        }
    }

    /// Whether this role may do what `needed` may.
    pub fn includes(self, needed: ProjectRole) -> bool {
        self >= needed
    }
}

impl TryFrom<String> for ProjectRole {
    type Error = Invalid;
    fn try_from(raw: String) -> Result<Self, Invalid> {
        Self::parse(&raw)
    }
}

impl From<ProjectRole> for String {
    fn from(role: ProjectRole) -> String {
        role.as_str().to_owned()
    }
}

impl std::fmt::Display for ProjectRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_are_ordered_and_read_back() {
        assert!(ProjectRole::Owner.includes(ProjectRole::Curator));
        assert!(ProjectRole::Curator.includes(ProjectRole::Reviewer));
        assert!(ProjectRole::Reviewer.includes(ProjectRole::Viewer));
        assert!(!ProjectRole::Viewer.includes(ProjectRole::Reviewer));
        assert!(!ProjectRole::Reviewer.includes(ProjectRole::Curator));
        for role in ProjectRole::ALL {
            assert_eq!(ProjectRole::parse(role.as_str()).unwrap(), role);
        }
        assert_eq!(ProjectRole::parse("admin").unwrap_err().field, "role");
    }
}
