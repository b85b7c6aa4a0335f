"""The paper's case studies (docs/design.md §7) and their statistics."""
from cbfgen.studies.stats import PairedTest, paired_test

__all__ = ["PairedTest", "paired_test"]
