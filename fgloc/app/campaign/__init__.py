"""Campaigns: many flights, seeds and methods in one command, each run a task on Dask
(:mod:`.spec` the YAML spec and its runs, :mod:`.task` one run on a worker, :mod:`.runner` the
scheduling, the table and resuming). The statistics are :mod:`evaluation.campaign`'s."""

from fgloc.app.campaign.runner import CampaignResult, read_rows, run_campaign
from fgloc.app.campaign.spec import CampaignSpec, CampaignSpecError, Estimator, MethodSpec, RunSpec, load_spec, spec_from_dict
from fgloc.app.campaign.task import RunStatus, execute

__all__ = ["CampaignResult", "CampaignSpec", "CampaignSpecError", "Estimator", "MethodSpec", "RunSpec", "RunStatus",
           "execute", "load_spec", "read_rows", "run_campaign", "spec_from_dict"]
