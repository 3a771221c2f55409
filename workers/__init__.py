"""workers: the plain functions a Ray task runs (training, evaluation, demonstrators, export).

Importing the package pins the numeric code path (`workers.numerics`) before any of its modules
loads torch, so that every process that trains or evaluates computes the same bits on any x86-64
CPU."""

from workers.numerics import pin

pin()
