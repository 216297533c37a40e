"""OpenCL plumbing: device choice, one context per process, cached program builds."""
