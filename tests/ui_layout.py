"""A stand-in for Blender's UILayout shared by the panel and dialog tests."""


class FakeLayout:
    """Stands in for UILayout: records labels, properties and operator buttons with their settings."""

    def __init__(self, log):
        self.log, self.enabled = log, True

    def _child(self, *args, **kwargs):
        return FakeLayout(self.log)

    row = column = box = _child

    def label(self, text="", icon="NONE"):
        self.log.append(("label", text))

    def prop(self, data, name, **kwargs):
        assert hasattr(data, name), name
        self.log.append(("prop", name))

    def operator(self, idname, text="", icon="NONE", depress=False):
        button = type("Button", (), {})()
        self.log.append(("operator", idname, text, button))
        return button
