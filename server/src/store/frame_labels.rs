//! Reviewers' labels of video fields. Never overwritten: each edit appends the next version of one rater's
//! label of one field, with who and when, and the current label is the latest version.

use async_trait::async_trait;
use carina_core::registration::{FieldParity, Mode};

use super::StoreResult;
use crate::domain::{JobId, Judgement, UserId, UserName};

#[derive(Debug, Clone, PartialEq)]
pub struct FrameLabel {
    pub job_id: JobId,
    pub frame: i64,
    pub field: FieldParity,
    pub rater_id: UserId,
    pub rater: UserName,
    /// 1 for a rater's first label of the field, one more with each edit.
    pub version: i64,
    /// The job's pose the rater reviewed.
    pub mode: Mode,
    pub judgement: Judgement,
    pub at: i64,
}

pub struct NewFrameLabel {
    pub job_id: JobId,
    pub frame: i64,
    pub field: FieldParity,
    pub rater_id: UserId,
    pub rater: UserName,
    pub mode: Mode,
    pub judgement: Judgement,
}

#[async_trait]
pub trait FrameLabelStore: Send + Sync {
    /// Appends the rater's next version of the field's label, recorded in the audit log. `expected` is the
    /// version the edit was made against (0: the rater had none); another is [`super::StoreError::Stale`],
    /// decided in the same transaction as the append.
    async fn label_field(
        &self,
        new: NewFrameLabel,
        expected: Option<i64>,
    ) -> StoreResult<FrameLabel>;
    /// Each rater's current label of each field of the job (cleared ones included, as the latest version to
    /// edit against), of one rater or all, in frame and field order.
    async fn current_labels(
        &self,
        job: JobId,
        rater: Option<UserId>,
    ) -> StoreResult<Vec<FrameLabel>>;
    /// Every version of every rater's label of one field, oldest first.
    async fn label_history(
        &self,
        job: JobId,
        frame: i64,
        field: FieldParity,
    ) -> StoreResult<Vec<FrameLabel>>;
}
