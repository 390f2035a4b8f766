"""The job records, for the jobs layer: they live with the store
(`sim_ctrl.store.records`, DESIGN import direction jobs -> store)."""

from sim_ctrl.store.records import (
    Claim,
    Failure,
    Job,
    JobParams,
    JobState,
    TemplateParameter,
    job_name,
)

__all__ = ["Claim", "Failure", "Job", "JobParams", "JobState", "TemplateParameter", "job_name"]
