//! The plan's life on the appliance: a header begins it, chunks fill the toolpath store in order,
//! a commit checks the digest and begins the whole-plan validation (a bounded slice of points per
//! cycle), and the verdict loads the plan or drops it. A check validates the same way and loads
//! nothing.
//!
//! The store is the caller's ([`Store`], about 330 kB): a `static` on a microcontroller, a box in
//! a process. [`PlanLifecycle`] takes anything that lends it mutably.

use core::borrow::BorrowMut;

use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::message::{
    PlanHeader, PlanParameters, PlanRef, PlanVerdict, Rejection, ToolpathChunk,
};
use kerf_protocol::link::toolpath::QuantizedPoint;

use super::interface::Refusal;
use super::kinematics::Arm;
use super::limits::Limits;
use super::store::{Store, StoreError};
use super::validate::{Summary, Validation};

/// A plan that passed validation and is in the store.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadedPlan {
    /// The plan's identifier and digest.
    pub plan: PlanRef,
    /// What validation found.
    pub summary: Summary,
}

/// A plan whose validation is under way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Validating {
    plan: PlanRef,
    check_only: bool,
    validation: Validation,
}

/// How a validation ended (the verdict for the host is kept as well).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Concluded {
    /// A commit passed: the plan is loaded.
    Loaded(LoadedPlan),
    /// A commit failed: the store is cleared.
    Rejected {
        /// The plan.
        plan: PlanRef,
        /// Why.
        rejection: Rejection,
    },
    /// A check ended, passed or not: the plan stays received, nothing loaded.
    Checked,
}

/// What a commit or a check leads to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Committed {
    /// The digest matched: the validation begins.
    Validating(Validating),
    /// The digest or the parameters failed: the verdict at once.
    Concluded(Concluded),
}

/// The toolpath store and the validation's budget and verdict.
#[derive(Debug)]
pub struct PlanLifecycle<S> {
    store: S,
    budget: u32,
    max_budget: u32,
    verdict: Option<PlanVerdict>,
}

impl<S: BorrowMut<Store>> PlanLifecycle<S> {
    /// An empty lifecycle over `store` (cleared), validating at most `points_per_cycle` points
    /// per cycle.
    pub fn new(mut store: S, points_per_cycle: u32) -> Self {
        store.borrow_mut().clear();
        Self {
            store,
            budget: points_per_cycle.max(1),
            max_budget: points_per_cycle.max(1),
            verdict: None,
        }
    }

    /// The points in the store (the loaded plan's, once one is loaded).
    pub fn points(&self) -> &[QuantizedPoint] {
        self.store.borrow().points()
    }

    /// The received plan's parameters.
    pub fn parameters(&self) -> Option<&PlanParameters> {
        self.store.borrow().parameters()
    }

    /// Sets the points validated per cycle, between 1 and the configured most.
    pub fn set_budget(&mut self, points: u32) {
        self.budget = points.clamp(1, self.max_budget);
    }

    /// The verdict on the last committed or checked plan, once.
    pub fn take_verdict(&mut self) -> Option<PlanVerdict> {
        self.verdict.take()
    }

    /// Begins receiving the plan `header` announces; any plan held before is dropped.
    pub fn begin(&mut self, header: &PlanHeader) -> Result<(), Refusal> {
        self.store.borrow_mut().begin(header).map_err(refusal)
    }

    /// Appends a chunk of the plan being received.
    pub fn append(&mut self, chunk: &ToolpathChunk) -> Result<(), Refusal> {
        self.store.borrow_mut().append(chunk).map_err(refusal)
    }

    /// Checks the received plan against `plan`'s digest and begins its validation; a digest or
    /// parameter failure is the verdict at once.
    pub fn commit(&mut self, plan: &PlanRef, check_only: bool, limits: &Limits) -> Committed {
        let store = self.store.borrow();
        let begun = store
            .finish(plan)
            .map_err(|e| Rejection {
                code: e.code,
                point_index: e.index,
            })
            .and_then(|()| match store.parameters() {
                Some(p) => Validation::begin(p, store.points(), limits),
                None => Err(Rejection {
                    code: ErrorCode::NoPlanHeader,
                    point_index: None,
                }),
            });
        match begun {
            Ok(validation) => Committed::Validating(Validating {
                plan: *plan,
                check_only,
                validation,
            }),
            Err(rejection) => {
                Committed::Concluded(self.conclude(*plan, check_only, Err(rejection)))
            }
        }
    }

    /// Validates one slice of `validating`; how it ended once it has.
    pub fn step(
        &mut self,
        validating: &mut Validating,
        limits: &Limits,
        arm: &Arm,
    ) -> Option<Concluded> {
        let outcome = validating.validation.step(
            self.store.borrow().points(),
            limits,
            arm,
            self.budget as usize,
        )?;
        Some(self.conclude(validating.plan, validating.check_only, outcome))
    }

    /// Ends `validating` unfinished because a fault latched.
    pub fn abandon(&mut self, validating: Validating) -> Concluded {
        let rejection = Rejection {
            code: ErrorCode::FaultLatched,
            point_index: None,
        };
        self.conclude(validating.plan, validating.check_only, Err(rejection))
    }

    /// Drops whatever plan the store holds.
    pub fn unload(&mut self) {
        self.store.borrow_mut().clear();
    }

    /// Records the verdict; a failed commit clears the store.
    fn conclude(
        &mut self,
        plan: PlanRef,
        check_only: bool,
        outcome: Result<Summary, Rejection>,
    ) -> Concluded {
        self.verdict = Some(PlanVerdict {
            plan,
            check_only,
            rejection: outcome.err(),
            needs: outcome.as_ref().ok().map(Summary::needs),
        });
        match (check_only, outcome) {
            (true, _) => Concluded::Checked,
            (false, Ok(summary)) => Concluded::Loaded(LoadedPlan { plan, summary }),
            (false, Err(rejection)) => {
                self.unload();
                Concluded::Rejected { plan, rejection }
            }
        }
    }
}

fn refusal(e: StoreError) -> Refusal {
    Refusal {
        code: e.code,
        detail: e.index.unwrap_or(0),
    }
}
