"""Segment sub-panel: cluster the active armature's action into behaviours (thesis chapter 5).

The operator runs :class:`addon.blender.segmentation.SegmentJob` as a cancellable job
(:mod:`addon.ui.jobs`: progress on the window manager's indicator, Esc stops it and leaves the
scene as it was) and reports :class:`InputError` as an ERROR.
"""

import bpy
from bpy.props import FloatProperty, IntProperty, StringProperty

from ..blender.segmentation import MARKER_PREFIX, SegmentJob
from ..body.errors import InputError
from ..segmentation.pipeline import LearnedMetric, SegmentationSettings
from .jobs import JobOperator
from .panels import SidebarSubPanel


class ARTICULA_OT_segment_behaviours(JobOperator, bpy.types.Operator):
    """Cluster the active armature's action into behaviours (markers, NLA strips, colour strips); Esc stops and \
leaves the scene as it was"""

    bl_idname = "articula.segment_behaviours"
    bl_label = "Segment Behaviours"
    bl_options = {"REGISTER", "UNDO"}
    job_name = "segmenting"

    metric_path: StringProperty(name="Metric", subtype="FILE_PATH",
                                description="Learned ITML metric (.npz); empty: Euclidean distance")
    primitives: IntProperty(name="Primitives", description="Ward primitives (words) K", default=21, min=2, max=128)
    window: IntProperty(name="Window", description="HDP window length in 30-Hz frames (½ overlap)",
                        default=15, min=4, max=60)
    seeds: IntProperty(name="Seeds", description="HDP runs per concentration pair; the best likelihood wins",
                       default=3, min=1, max=10)
    seed: IntProperty(name="First Seed", description="The first HDP seed (seeds First Seed … + Seeds − 1)",
                      default=0, min=0)
    min_seconds: FloatProperty(name="Shortest Behaviour", description="Shorter behaviour runs join a neighbour",
                               default=SegmentationSettings.min_behaviour_s, min=0.0, soft_max=10.0,
                               unit="TIME_ABSOLUTE")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and obj.animation_data is not None \
            and obj.animation_data.action is not None

    def execute(self, context):
        try:
            metric = LearnedMetric.load(bpy.path.abspath(self.metric_path)) if self.metric_path else None
            settings = SegmentationSettings(n_primitives=self.primitives, window=self.window,
                                            seeds=tuple(range(self.seed, self.seed + self.seeds)),
                                            min_behaviour_s=self.min_seconds)
            job = SegmentJob(context.active_object, metric=metric, settings=settings, scene=context.scene)
        except InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        return self.start(context, job)

    def done(self, context, segmented):
        _, intervals, result = segmented
        self.report({"INFO"}, f"{result.n_behaviours} behaviours in {len(intervals)} intervals")
        return {"FINISHED"}


class ARTICULA_PT_segment(SidebarSubPanel, bpy.types.Panel):
    """Behaviour segmentation of the active armature's motion."""

    bl_idname = "ARTICULA_PT_segment"
    bl_label = "Segment"

    def draw(self, context):
        layout = self.layout
        col = layout.column(align=True)
        col.operator(ARTICULA_OT_segment_behaviours.bl_idname, icon="SEQ_STRIP_DUPLICATE")
        found = sorted({m.name[len(MARKER_PREFIX):] for m in context.scene.timeline_markers
                        if m.name.startswith(MARKER_PREFIX)})
        if found:
            col.label(text=f"{len(found)} behaviours on the timeline", icon="MARKER_HLT")


classes = (ARTICULA_OT_segment_behaviours, ARTICULA_PT_segment)
