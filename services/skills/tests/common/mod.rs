//! Set-up shared by the skills integration tests.

#![allow(clippy::unwrap_used, dead_code)]

use dqdmp_dq::Udq;
use dqdmp_msgs::{LearnMethod, LearnRequest};
use dqdmp_skills::LocalSkills;
use dqdmp_skills::store::NewDemonstration;
use dqdmp_skills::synthetic::Foam;
use dqdmp_skills_api::api::SkillsApi;
use std::time::Duration;

/// Stores a noise-free foam demonstration of `duration` s with the hands starting at `left`
/// and `right`, and learns the skill `foam` from it (coupled, N = 30, K = 25, α_s = 0.1).
pub async fn learn_foam(api: &LocalSkills, left: &Udq, right: &Udq, duration: f64) {
    let (l, r) = Foam::between(left, right, duration).sample(100.0, 0.0, 0.0, 5);
    let demo = api
        .0
        .store_demonstration(NewDemonstration::bimanual("foam", l, r))
        .unwrap();
    tokio::time::timeout(
        Duration::from_secs(60),
        api.learn(
            "foam",
            LearnRequest {
                demonstration: demo.id,
                method: LearnMethod::Coupled,
                basis: Some(30),
                k: Some(25.0),
                alpha_s: Some(0.1),
            },
        ),
    )
    .await
    .expect("learning timed out")
    .unwrap();
}
