"""The console's live streams: the camera as MJPEG and the table's top view as SSE.

`frames` and `topview` are the pure parts (annotation, JPEG encoding, decimation, the arm's
top-view geometry); `feeds` holds the Zenoh subscriptions, declared only while a client watches.
Everything here runs in the gateway's process, never in the loop's.
"""
