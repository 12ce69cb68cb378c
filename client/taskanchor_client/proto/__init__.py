"""Generated gRPC stubs of proto/taskanchor/v1/policy.proto; regenerate with `make proto`."""
