"""The network: Zenoh sessions and the flags every entry point shares (:mod:`fleet.net.session`),
the frame every role process shares (:mod:`fleet.net.role`), and security, split by idea:
identities and credentials (:mod:`fleet.net.identity`, made by :mod:`fleet.net.pki`), the
access control built from the run's keys (:mod:`fleet.net.acl`) and origin tags
(:mod:`fleet.net.origin`)."""
