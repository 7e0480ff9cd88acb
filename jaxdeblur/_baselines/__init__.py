"""Baselines the method is compared with (EDI, Pan et al. 2019)."""

from . import edi as edi
