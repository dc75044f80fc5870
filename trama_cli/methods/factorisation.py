"""VDN, QMIX and QPLEX: value factorisation alone, so a method is only "which mixer" (every hook the contract's
no-op). EMC and LAGMA build on QPLEX and QMIX."""

from __future__ import annotations

from trama_cli.learn.methods import Method


class VDN(Method):
    name = "vdn"
    mixer_kind = "vdn"


class QMIX(Method):
    name = "qmix"
    mixer_kind = "qmix"


class QPLEX(Method):
    name = "qplex"
    mixer_kind = "qplex"
