"""Intervals ⇄ Blender's timeline: scene markers and NLA strips on an armature.

Interval frames are 0-based indices into the analysed sequence; ``frame_start`` is the scene
frame of index 0.  Markers carry the label (``<prefix><label>``) at each interval's first frame;
NLA strips play the armature's action over each interval, named by the label.
"""


from ..body.errors import InputError
from ..body.intervals import Interval


def write_markers(scene, intervals, frame_start=1, prefix=""):
    """Replace the markers named ``prefix…`` with one per interval; returns the new markers."""
    for marker in [m for m in scene.timeline_markers if prefix and m.name.startswith(prefix)]:
        scene.timeline_markers.remove(marker)
    return [scene.timeline_markers.new(f"{prefix}{iv.label}", frame=frame_start + iv.start) for iv in intervals]


def read_markers(scene, prefix="", frame_end=None):
    """Intervals from markers named ``prefix…``: each runs until the next such marker."""
    markers = sorted((m for m in scene.timeline_markers if m.name.startswith(prefix)), key=lambda m: m.frame)
    if not markers:
        raise InputError(f"the scene has no timeline markers named {prefix!r}…", source=scene.name, where="markers")
    end = scene.frame_end + 1 if frame_end is None else frame_end
    stops = [m.frame for m in markers[1:]] + [end]
    first = scene.frame_start
    return [Interval(m.name[len(prefix):], m.frame - first, stop - first) for m, stop in zip(markers, stops)
            if stop > m.frame]


def write_nla_strips(obj, intervals, track_name, frame_start=1, action=None):
    """A new NLA track on ``obj`` with one strip per interval, playing ``action`` (default: the
    object's active action) over that interval; an existing track of that name is replaced."""
    action = action or (obj.animation_data.action if obj.animation_data else None)
    if action is None:
        raise InputError("the object has no action to place in NLA strips", source=obj.name)
    data = obj.animation_data or obj.animation_data_create()
    old = data.nla_tracks.get(track_name)
    if old is not None:
        data.nla_tracks.remove(old)
    track = data.nla_tracks.new()
    track.name = track_name
    strips = []
    for iv in sorted(intervals, key=lambda iv: iv.start):
        start = frame_start + iv.start
        strip = track.strips.new(iv.label, start, action)
        strip.action_frame_start = start
        strip.action_frame_end = frame_start + iv.end
        strip.frame_end = frame_start + iv.end
        strips.append(strip)
    return strips


def read_nla_strips(obj, track_name, frame_start=1):
    """Intervals from the strips of an NLA track (label = strip name)."""
    data = obj.animation_data
    track = data.nla_tracks.get(track_name) if data else None
    if track is None:
        raise InputError(f"no NLA track named {track_name!r}", source=obj.name, where="nla_tracks")
    return [Interval(s.name.rsplit(".", 1)[0] if s.name[-4:-3] == "." and s.name[-3:].isdigit() else s.name,
                     int(round(s.frame_start)) - frame_start, int(round(s.frame_end)) - frame_start)
            for s in track.strips]
