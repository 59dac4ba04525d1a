"""pytest entry: the self tests of `oneocc_ref.selftest` (also runnable without pytest:
`python -m oneocc_ref.selftest`)."""

import torch

from oneocc_ref import selftest

torch.set_num_threads(min(2, torch.get_num_threads()))

for _t in selftest.TESTS:
    globals()[_t.__name__] = _t
