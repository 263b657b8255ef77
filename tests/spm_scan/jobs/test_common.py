"""What every job shares: the sample read and prepared once."""

from __future__ import annotations

import pytest

from spm_scan.base.errors import ConfigError
from spm_scan.jobs.common import job_sample, prepare_sample
from spm_scan.sample.levelling import Preprocessing
from spm_scan.sample.spec import SampleSpec


def test_a_job_takes_its_prepared_sample_and_refuses_another():
    spec = SampleSpec(path="pto-particles")
    ps = prepare_sample(spec)
    assert job_sample(spec, ps) is ps  # not read again
    assert job_sample(None, None) is None  # an external node carries the sample
    other = SampleSpec(path="pto-particles", preprocessing=Preprocessing(plane=True))
    with pytest.raises(ConfigError, match="not the job's"):
        job_sample(other, ps)  # the same file prepared otherwise is another sample
    with pytest.raises(ConfigError, match="not the job's"):
        job_sample(None, ps)
