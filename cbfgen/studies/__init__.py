"""The paper's case studies (DESIGN §7) and their statistics."""
from cbfgen.studies.stats import PairedTest, paired_test

__all__ = ["PairedTest", "paired_test"]
