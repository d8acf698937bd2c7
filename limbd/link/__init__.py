"""The only code that touches a port: open, read in a thread, request/ack, device bring-up."""
