"""One router per part of the API; each only decodes, calls the service, and encodes."""
