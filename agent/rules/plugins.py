"""Rule plugins: modules outside `agent` that define rules, named by $FORMATION_COSIM_RULES.

`load_plugins` imports them; their ``@register`` (`agent.rules.register`) adds their rules.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import threading

from ..errors import RuleError

#: Environment variable naming plugin modules that define rules: comma-separated dotted module
#: names (``mypkg.my_rules``) or paths of ``.py`` files. `load_plugins` imports them; the
#: orchestrator calls it when a run starts and every agent process when it starts (agent
#: processes inherit the orchestrator's environment), so a rule defined outside `agent` reaches
#: the agents over Zenoh too.
PLUGINS_ENV = "FORMATION_COSIM_RULES"

_loaded_plugins: set[str] = set()
_plugins_lock = threading.Lock()


def _is_path(item: str) -> bool:
    return item.endswith(".py") or os.sep in item


def _plugin_items(spec: str) -> list[str]:
    """The items of a plugin list, paths made absolute (so that each is imported once)."""
    items = (s.strip() for s in spec.split(","))
    return [os.path.abspath(s) if _is_path(s) else s for s in items if s]


def _imported_file(path: str) -> bool:
    """Whether the file ``path`` is imported already, under any module name (e.g. by pytest)."""
    real = os.path.realpath(path)
    for mod in list(sys.modules.values()):
        f = getattr(mod, "__file__", None)
        if isinstance(f, str) and os.path.realpath(f) == real:
            return True
    return False


def _import_file(path: str) -> None:
    mod_name = "formation_cosim_rules_" + os.path.splitext(os.path.basename(path))[0]
    mod_spec = importlib.util.spec_from_file_location(mod_name, path)
    if mod_spec is None or mod_spec.loader is None:
        raise ImportError(f"not a Python file: {path}")
    module = importlib.util.module_from_spec(mod_spec)
    sys.modules[mod_name] = module
    try:
        mod_spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(mod_name, None)
        raise


def load_plugins(spec: str | None = None) -> list[str]:
    """Import the plugin modules named by ``spec`` (default: ``$FORMATION_COSIM_RULES``) that are
    not imported yet; returns the ones this call imported. Their ``@register`` adds their rules.

    Idempotent and cheap when there is nothing new: call it at every entry point. A file that is
    imported already under another module name (a test module pytest imported) is not imported
    again. Raises `RuleError` naming a plugin that cannot be imported.
    """
    spec = os.environ.get(PLUGINS_ENV, "") if spec is None else spec
    done = []
    with _plugins_lock:
        for item in _plugin_items(spec):
            if item in _loaded_plugins:
                continue
            try:
                if item in sys.modules or (_is_path(item) and _imported_file(item)):
                    _loaded_plugins.add(item)
                    continue
                if _is_path(item):
                    _import_file(item)
                else:
                    importlib.import_module(item)
            except Exception as exc:
                raise RuleError(f"{PLUGINS_ENV}: cannot import rule plugin {item!r}: "
                                f"{type(exc).__name__}: {exc}") from None
            _loaded_plugins.add(item)
            done.append(item)
    return done


def pending_plugins() -> list[str]:
    """The plugins $FORMATION_COSIM_RULES names that `load_plugins` has not imported yet."""
    return [s for s in _plugin_items(os.environ.get(PLUGINS_ENV, "")) if s not in _loaded_plugins]
