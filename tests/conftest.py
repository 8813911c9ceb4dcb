from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MODEL_FILES = sorted((ROOT / "models").glob("*.xml"))


@pytest.fixture(params=[p.stem for p in MODEL_FILES])
def model_name(request) -> str:
    return request.param
