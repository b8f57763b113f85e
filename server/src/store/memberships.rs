//! Who is in which project, in which role. The accounts say who someone is; this says what they may touch.

use async_trait::async_trait;

use super::accounts::User;
use super::StoreResult;
use crate::domain::{ProjectId, ProjectRole, UserId, UserName};

#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    pub project_id: ProjectId,
    pub user: User,
    pub role: ProjectRole,
    pub granted_at: i64,
    pub granted_by: UserName,
}

#[async_trait]
pub trait MembershipStore: Send + Sync {
    async fn role_in(&self, user: UserId, project: ProjectId) -> StoreResult<Option<ProjectRole>>;
    /// Every project this person has a role in.
    async fn projects_of(&self, user: UserId) -> StoreResult<Vec<(ProjectId, ProjectRole)>>;
    /// The project's members, owners first.
    async fn members(&self, project: ProjectId) -> StoreResult<Vec<Member>>;
    /// Gives `user` this role in the project (a new member, or another role), recorded in the audit log. A
    /// change that would leave the project without an owner is a conflict.
    async fn set_role(
        &self,
        project: ProjectId,
        user: UserId,
        role: ProjectRole,
        by: &UserName,
    ) -> StoreResult<Member>;
    /// Takes `user` out of the project; the last owner cannot be taken out.
    async fn remove_member(
        &self,
        project: ProjectId,
        user: UserId,
        by: &UserName,
    ) -> StoreResult<()>;
}
