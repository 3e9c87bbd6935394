"""pdmp services: transport (Eclipse Zenoh), the sampler / planner / map-trainer services, the client
and the ``pdmp`` command line. The core library (``pdmp``) never imports from here."""
