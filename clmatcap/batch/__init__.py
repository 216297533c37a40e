"""Batch work: finding MatCaps, planning their outputs, running the
conversions in parallel, and the run report; manifests describe a job."""
