"""The base of every configuration model, daemon and adapters alike (imports only pydantic).

Unknown keys are errors, values are frozen once loaded, and NaN or infinity is refused everywhere:
no safety key may silently take a value that compares false with every bound.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
