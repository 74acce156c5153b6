"""The ground link: the Zenoh session, its access list, and the bridge between the network's
threads and the loop (bounded mailboxes in, a publisher out). It implements
:class:`roverd.loop.ports.GroundLink`; the loop never imports it.
"""
