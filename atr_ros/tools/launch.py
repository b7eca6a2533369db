"""`atr launch FILE [NAME:=VALUE ...]`: run a ROS 2 XML launch file (launch/*.launch.xml) with the
project's process group, where the `launch` package is not installed. The same file runs with
`ros2 launch atr_ros FILE` in a workspace; `atr launch` reads the subset of the XML front-end that
our launch files use and refuses anything else by name (a tag, an attribute or a substitution),
so a file never means one thing here and another there:

- tags: launch, arg (name, default, description), let (name, value), include (file; arg
  children), group (scoped; children), push-ros-namespace (namespace), set_env (name, value),
  node (pkg, exec, name, namespace, output, args, ros_args; param (from | name + value), remap
  (from, to) and env (name, value) children), executable (cmd, name, output, cwd; env children);
  every action takes `if` / `unless`;
- substitutions: $(var NAME), $(env NAME [DEFAULT]), $(find-pkg-share PKG), $(exec-in-package
  EXE PKG), $(dirname), $(eval EXPR) with EXPR made of numbers, strings, comparisons, and/or/not
  and arithmetic (no calls, no names: `launch`'s eval runs any Python, this one refuses it);
- scoping as `launch` does it: an include's arguments are set in the including scope, a group
  (scoped by default) keeps its arguments, namespaces and environment to itself.

Only atr_ros's executables run (`pkg="atr_ros"`): another package's node needs `ros2 launch`.
Each process writes its output to LOG_DIR/NAME.log (and to the terminal with `output="screen"`,
prefixed by its name). Ctrl-C / SIGTERM sends SIGINT to every process at once (SIGTERM, then
SIGKILL, to one still running after STOP_TIMEOUT_S); the exit status is 0 when every process
ended with 0, else 1. A file that breaks these rules: one line naming the file and the problem,
exit 2.
"""
from __future__ import annotations

import argparse
import ast
import operator
import os
import shlex
import signal
import sys
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

PACKAGE = "atr_ros"
#: after Ctrl-C, how long the processes get to end before SIGTERM and SIGKILL
STOP_TIMEOUT_S = 10.0
#: the executables `pkg="atr_ros"` may name
EXECUTABLES = ("detector", "fusion", "atr")
SUBSTITUTIONS = ("var", "env", "find-pkg-share", "exec-in-package", "dirname", "eval")
#: tag -> the attributes it takes (`if` and `unless` on every action)
TAGS = {
    "launch": set(),
    "arg": {"name", "default", "description"},
    "let": {"name", "value"},
    "include": {"file"},
    "group": {"scoped"},
    "push-ros-namespace": {"namespace"},
    "push_ros_namespace": {"namespace"},
    "set_env": {"name", "value"},
    "node": {"pkg", "exec", "name", "namespace", "output", "args", "ros_args"},
    "executable": {"cmd", "name", "output", "cwd"},
}
CHILD_TAGS = {"include": {"arg": {"name", "value"}},
              "node": {"param": {"name", "value", "from"}, "remap": {"from", "to"}, "env": {"name", "value"}},
              "executable": {"env": {"name", "value"}}}
CONDITIONS = {"if", "unless"}


class LaunchError(ValueError):
    """A launch file atr launch cannot run; the message names the file and the problem."""


# --- substitutions -------------------------------------------------------------------------------

@dataclass
class Sub:
    """$(name arg ...); each argument is a list of text pieces and Subs."""

    name: str
    args: list[list]


class _Parser:
    """The launch front-end's substitution grammar (launch/share/launch/frontend/grammar.lark):
    text with $(NAME ARG ...) substitutions, arguments separated by one space, an argument made
    of unquoted text and substitutions or a quoted template, backslash escapes."""

    def __init__(self, text: str, where: str):
        self.s, self.i, self.where = text, 0, where

    def error(self, what: str) -> LaunchError:
        return LaunchError(f"{self.where}: {what} in {self.s!r} (at character {self.i})")

    def template(self, stop: str = "") -> list:
        """Fragments up to the end (or the closing quote `stop`)."""
        return self._pieces(stop)

    def _pieces(self, stops: str) -> list:
        """Text and substitutions up to the end or one of the characters `stops`."""
        out, text = [], []
        while self.i < len(self.s) and self.s[self.i] not in stops:
            c = self.s[self.i]
            if c == "\\" and self.i + 1 < len(self.s):
                text.append(self.s[self.i + 1])
                self.i += 2
            elif self.s.startswith("$(", self.i):
                if text:
                    out.append("".join(text))
                    text = []
                out.append(self.substitution())
            else:
                text.append(c)
                self.i += 1
        if text:
            out.append("".join(text))
        return out

    def substitution(self) -> Sub:
        self.i += 2
        start = self.i
        while self.i < len(self.s) and (self.s[self.i].isalnum() or self.s[self.i] in "_-"):
            self.i += 1
        name = self.s[start:self.i]
        if not name:
            raise self.error("a substitution without a name")
        args = []
        while self.i < len(self.s) and self.s[self.i] == " ":
            self.i += 1
            args.append(self.argument())
        if self.i >= len(self.s) or self.s[self.i] != ")":
            raise self.error(f"$({name} ...) is not closed")
        self.i += 1
        return Sub(name, args)

    def argument(self) -> list:
        if self.i < len(self.s) and self.s[self.i] in "'\"":
            quote = self.s[self.i]
            self.i += 1
            value = self.template(stop=quote)
            if self.i >= len(self.s):
                raise self.error(f"an unclosed {quote} quote")
            self.i += 1
            return value
        return self._pieces(" )")


def parse_substitutions(text: str, where: str = "") -> list:
    """Pieces of `text`: strings and Subs."""
    return _Parser(text, where).template()


_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
           ast.FloorDiv: operator.floordiv, ast.Mod: operator.mod}
_COMPARE = {ast.Eq: operator.eq, ast.NotEq: operator.ne, ast.Lt: operator.lt, ast.LtE: operator.le,
            ast.Gt: operator.gt, ast.GtE: operator.ge}


def safe_eval(expr: str, where: str):
    """The value of a small Python expression: literals, comparisons, and/or/not, arithmetic."""
    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, str, bool)):
            return node.value
        if isinstance(node, ast.BoolOp):
            values = [ev(v) for v in node.values]
            return all(values) if isinstance(node.op, ast.And) else any(values)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.Not, ast.USub)):
            v = ev(node.operand)
            return (not v) if isinstance(node.op, ast.Not) else -v
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            return _BINARY[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.Compare) and all(type(op) in _COMPARE for op in node.ops):
            left = ev(node.left)
            for op, right in zip(node.ops, node.comparators):
                r = ev(right)
                if not _COMPARE[type(op)](left, r):
                    return False
                left = r
            return True
        raise LaunchError(f"{where}: $(eval {expr!r}) uses {type(node).__name__}, which atr launch does not "
                          "evaluate (numbers, strings, comparisons, and/or/not, arithmetic only)")
    try:
        return ev(ast.parse(expr.strip(), mode="eval"))
    except SyntaxError as e:
        raise LaunchError(f"{where}: $(eval {expr!r}) is not an expression: {e.msg}") from None
    except (TypeError, ZeroDivisionError) as e:
        raise LaunchError(f"{where}: $(eval {expr!r}) failed: {e}") from None


def share_directory(package: str, where: str) -> str:
    if package != PACKAGE:
        raise LaunchError(f"{where}: $(find-pkg-share {package}): atr launch knows only {PACKAGE}'s share "
                          "directory (run other packages' files with ros2 launch)")
    from atr_ros.paths import share_dir
    return share_dir()


def package_executable(name: str, package: str, where: str) -> str:
    """Where an atr_ros executable is: beside the running `atr` (lib/atr_ros in a workspace, the
    venv's bin), beside this Python, or on PATH."""
    if package != PACKAGE or name not in EXECUTABLES:
        raise LaunchError(f"{where}: atr launch runs only {PACKAGE}'s executables ({', '.join(EXECUTABLES)}), "
                          f"not '{name}' of package '{package}' (that needs ros2 launch)")
    import shutil
    for folder in (os.path.dirname(os.path.abspath(sys.argv[0] or "")), os.path.dirname(sys.executable)):
        cand = os.path.join(folder, name)
        if os.path.isfile(cand) and os.access(cand, os.X_OK):
            return cand
    return shutil.which(name) or name


# --- scopes and the walk -------------------------------------------------------------------------

@dataclass
class Scope:
    configs: dict[str, str]
    env: dict[str, str]
    namespace: str = ""

    def child(self) -> "Scope":
        return Scope(dict(self.configs), dict(self.env), self.namespace)


@dataclass
class ProcessSpec:
    name: str
    argv: list[str]
    env: dict[str, str]
    screen: bool
    cwd: str | None = None


@dataclass
class Launch:
    """What a launch file and its includes declare and start."""

    declared: dict[str, tuple[str | None, str]] = field(default_factory=dict)   # name -> (default, description)
    processes: list[ProcessSpec] = field(default_factory=list)


class Walker:
    def __init__(self, given: dict[str, str]):
        self.given = dict(given)
        self.launch = Launch()
        self._names: dict[str, int] = {}

    # -- substitution values ----------------------------------------------------------------

    def value(self, pieces: list, scope: Scope, where: str) -> str:
        return "".join(p if isinstance(p, str) else self.perform(p, scope, where) for p in pieces)

    def text(self, raw: str, scope: Scope, where: str) -> str:
        return self.value(parse_substitutions(raw, where), scope, where)

    def perform(self, sub: Sub, scope: Scope, where: str) -> str:
        args = [self.value(a, scope, where) for a in sub.args]
        name = sub.name
        if name not in SUBSTITUTIONS:
            raise LaunchError(f"{where}: substitution $({name}) is not supported by atr launch "
                              f"(supported: {', '.join(SUBSTITUTIONS)}); run the file with ros2 launch")
        need = {"var": (1, 1), "env": (1, 2), "find-pkg-share": (1, 1), "exec-in-package": (2, 2),
                "dirname": (0, 0), "eval": (1, 1)}[name]
        if not need[0] <= len(args) <= need[1]:
            raise LaunchError(f"{where}: $({name}) takes {need[0]}" + (f" to {need[1]}" if need[1] != need[0] else "")
                              + f" argument(s), got {len(args)}")
        if name == "var":
            if args[0] not in scope.configs:
                raise LaunchError(f"{where}: $(var {args[0]}): no argument '{args[0]}' is set here")
            return scope.configs[args[0]]
        if name == "env":
            if args[0] in scope.env:
                return scope.env[args[0]]
            if len(args) == 2:
                return args[1]
            raise LaunchError(f"{where}: $(env {args[0]}): the environment variable is not set")
        if name == "find-pkg-share":
            return share_directory(args[0], where)
        if name == "exec-in-package":
            return package_executable(args[0], args[1], where)
        if name == "dirname":
            return os.path.dirname(os.path.abspath(where))
        return str(safe_eval(args[0], where))

    def condition(self, el: ET.Element, scope: Scope, where: str) -> bool:
        for attr, want in (("if", True), ("unless", False)):
            raw = el.get(attr)
            if raw is None:
                continue
            v = self.text(raw, scope, where).strip().lower()
            if v not in ("true", "1", "false", "0"):
                raise LaunchError(f"{where}: <{el.tag} {attr}=\"{raw}\"> is '{v}', not true/false/1/0")
            if (v in ("true", "1")) != want:
                return False
        return True

    # -- files and tags ----------------------------------------------------------------------

    def run_file(self, path: str, scope: Scope) -> None:
        if path.endswith((".py", ".yaml", ".yml")):
            raise LaunchError(f"{path}: atr launch reads XML launch files (*.launch.xml); Python and YAML "
                              "launch files need ros2 launch")
        try:
            root = ET.parse(path).getroot()
        except FileNotFoundError:
            raise LaunchError(f"{path}: launch file not found") from None
        except ET.ParseError as e:
            raise LaunchError(f"{path}: not valid XML: {e}") from None
        except OSError as e:
            raise LaunchError(f"{path}: cannot read the launch file: {e}") from None
        if root.tag != "launch":
            raise LaunchError(f"{path}: the root element is <{root.tag}>, not <launch> (atr launch reads the "
                              "XML front-end; YAML and Python launch files need ros2 launch)")
        self._check(root, path, TAGS["launch"])
        for el in root:
            self.action(el, scope, path)

    def _check(self, el: ET.Element, where: str, allowed: set, conditions: bool = True) -> None:
        extra = set(el.attrib) - allowed - (CONDITIONS if conditions else set())
        if extra:
            raise LaunchError(f"{where}: <{el.tag}> attribute(s) {', '.join(sorted(extra))} are not supported by "
                              f"atr launch (supported: {', '.join(sorted(allowed | CONDITIONS)) or 'none'})")

    def _need(self, el: ET.Element, attr: str, where: str) -> str:
        v = el.get(attr)
        if v is None:
            raise LaunchError(f"{where}: <{el.tag}> needs the attribute '{attr}'")
        return v

    def action(self, el: ET.Element, scope: Scope, where: str) -> None:
        if not isinstance(el.tag, str):          # a comment or processing instruction
            return
        if el.tag not in TAGS or el.tag == "launch":
            raise LaunchError(f"{where}: <{el.tag}> is not supported by atr launch (supported: "
                              f"{', '.join(t for t in TAGS if t not in ('launch', 'push_ros_namespace'))}); "
                              "run the file with ros2 launch")
        self._check(el, where, TAGS[el.tag])
        if el.tag != "group":
            for child in el:
                if isinstance(child.tag, str) and child.tag not in CHILD_TAGS.get(el.tag, {}):
                    raise LaunchError(f"{where}: <{child.tag}> inside <{el.tag}> is not supported by atr launch")
        if not self.condition(el, scope, where):
            return
        getattr(self, "tag_" + el.tag.replace("-", "_"))(el, scope, where)

    def tag_arg(self, el, scope, where):
        name = self._need(el, "name", where)
        default = el.get("default")
        self.launch.declared.setdefault(name, (default, el.get("description", "")))
        if name in scope.configs:
            return
        if default is not None:
            scope.configs[name] = self.text(default, scope, where)
        else:
            raise LaunchError(f"{where}: argument '{name}' is required (give {name}:=VALUE)")

    def tag_let(self, el, scope, where):
        scope.configs[self._need(el, "name", where)] = self.text(self._need(el, "value", where), scope, where)

    def tag_include(self, el, scope, where):
        path = self.text(self._need(el, "file", where), scope, where)
        if not os.path.isabs(path):
            path = os.path.join(os.path.dirname(os.path.abspath(where)), path)
        for child in el:
            if not isinstance(child.tag, str):
                continue
            self._check(child, where, CHILD_TAGS["include"]["arg"], conditions=False)
            scope.configs[self._need(child, "name", where)] = self.text(self._need(child, "value", where), scope, where)
        self.run_file(path, scope)

    def tag_group(self, el, scope, where):
        raw = el.get("scoped", "true").strip().lower()
        if raw not in ("true", "false"):
            raise LaunchError(f"{where}: <group scoped=\"{raw}\">: scoped is true or false")
        inner = scope.child() if raw == "true" else scope
        for child in el:
            self.action(child, inner, where)

    def tag_push_ros_namespace(self, el, scope, where):
        ns = self.text(self._need(el, "namespace", where), scope, where)
        if ns.startswith("/"):
            scope.namespace = ns.strip("/")
        elif ns.strip("/"):
            scope.namespace = "/".join(p for p in (scope.namespace, ns.strip("/")) if p)

    def tag_set_env(self, el, scope, where):
        scope.env[self._need(el, "name", where)] = self.text(self._need(el, "value", where), scope, where)

    def _env_children(self, el, scope, where) -> dict:
        env = dict(scope.env)
        for child in el:
            if isinstance(child.tag, str) and child.tag == "env":
                self._check(child, where, CHILD_TAGS[el.tag]["env"], conditions=False)
                env[self._need(child, "name", where)] = self.text(self._need(child, "value", where), scope, where)
        return env

    def _unique(self, name: str) -> str:
        n = self._names.get(name, 0)
        self._names[name] = n + 1
        return name if n == 0 else f"{name}_{n + 1}"

    def _screen(self, el, scope, where) -> bool:
        out = self.text(el.get("output", "log"), scope, where)
        if out not in ("screen", "log", "both"):
            raise LaunchError(f"{where}: <{el.tag} output=\"{out}\">: screen, log or both")
        return out in ("screen", "both")

    def tag_node(self, el, scope, where):
        pkg = self.text(self._need(el, "pkg", where), scope, where)
        exe = self.text(self._need(el, "exec", where), scope, where)
        argv = [package_executable(exe, pkg, where)]
        argv += split_command(el.get("args", ""), self, scope, where)
        ros = []
        name = self.text(el.get("name"), scope, where) if el.get("name") else None
        ns = self.text(el.get("namespace", ""), scope, where)
        if not ns.startswith("/"):
            ns = "/".join(p for p in (scope.namespace, ns.strip("/")) if p)
        ns = "/" + ns.strip("/") if ns.strip("/") else ""
        if name:
            ros += ["-r", f"__node:={name}"]
        if ns:
            ros += ["-r", f"__ns:={ns}"]
        for child in el:
            if not isinstance(child.tag, str):
                continue
            if child.tag == "param":
                self._check(child, where, CHILD_TAGS["node"]["param"], conditions=False)
                if child.get("from") is not None:
                    if set(child.attrib) != {"from"}:
                        raise LaunchError(f"{where}: <param from=...> takes no other attribute")
                    ros += ["--params-file", self.text(child.get("from"), scope, where)]
                else:
                    ros += ["-p", f"{self.text(self._need(child, 'name', where), scope, where)}:="
                                  f"{self.text(self._need(child, 'value', where), scope, where)}"]
            elif child.tag == "remap":
                self._check(child, where, CHILD_TAGS["node"]["remap"], conditions=False)
                ros += ["-r", f"{self.text(self._need(child, 'from', where), scope, where)}:="
                              f"{self.text(self._need(child, 'to', where), scope, where)}"]
        ros += split_command(el.get("ros_args", ""), self, scope, where)
        argv += ["--ros-args", *ros]
        label = "_".join(p for p in (ns.strip("/").replace("/", "_"), name or exe) if p)
        self.launch.processes.append(ProcessSpec(self._unique(label), argv, self._env_children(el, scope, where),
                                                 self._screen(el, scope, where)))

    def tag_executable(self, el, scope, where):
        argv = split_command(self._need(el, "cmd", where), self, scope, where)
        if not argv:
            raise LaunchError(f"{where}: <executable cmd=\"\"> is empty")
        name = self.text(el.get("name"), scope, where) if el.get("name") else os.path.basename(argv[0])
        cwd = self.text(el.get("cwd"), scope, where) if el.get("cwd") else None
        self.launch.processes.append(ProcessSpec(self._unique(name), argv, self._env_children(el, scope, where),
                                                 self._screen(el, scope, where), cwd))


def split_command(raw: str, walker: Walker, scope: Scope, where: str) -> list[str]:
    """A command line as `launch` splits it: text pieces by shlex, a substitution's value never
    split but joined to the text touching it."""
    out: list[str] = []
    arg: list[str] | None = None
    for piece in parse_substitutions(raw, where) if raw else []:
        if isinstance(piece, str):
            tokens = shlex.split(piece)
            if not tokens:
                if arg is not None:
                    out.append("".join(arg))
                    arg = None
                continue
            if piece[0].isspace() and arg is not None:
                out.append("".join(arg))
                arg = None
            first, *rest = tokens
            arg = (arg or []) + [first]
            if rest:
                out.append("".join(arg))
                out.extend(rest[:-1])
                arg = [rest[-1]]
            if piece[-1].isspace():
                out.append("".join(arg))
                arg = None
        else:
            arg = (arg or []) + [walker.perform(piece, scope, where)]
    if arg is not None:
        out.append("".join(arg))
    return out


def load_launch(path: str, given: dict[str, str], env: dict | None = None) -> Launch:
    """Walk a launch file with the arguments `given`; LaunchError on anything atr launch refuses,
    including an argument that neither the file nor its includes declare."""
    walker = Walker(given)
    # as `ros2 launch` does: the command line's arguments are set before the file runs
    walker.run_file(path, Scope(dict(given), dict(os.environ if env is None else env)))
    unknown = sorted(set(given) - set(walker.launch.declared))
    if unknown:
        raise LaunchError(f"{path}: argument(s) {', '.join(unknown)} are not declared by the file or its includes "
                          f"(declared: {', '.join(sorted(walker.launch.declared))})")
    return walker.launch


# --- running ----------------------------------------------------------------------------------------

def _follow(path: str, prefix: str, done: threading.Event) -> None:
    """Copy the lines a process writes to its log onto our stdout, prefixed by its name."""
    pos = 0
    while True:
        try:
            with open(path, "rb") as f:
                f.seek(pos)
                chunk = f.read()
        except FileNotFoundError:
            chunk = b""
        if chunk:
            end = chunk.rfind(b"\n") + 1
            if end:
                for line in chunk[:end].decode(errors="replace").splitlines():
                    print(f"[{prefix}] {line}", flush=True)
                pos += end
        elif done.is_set():
            return
        time.sleep(0.1)


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, dict[str, str]]:
    p = argparse.ArgumentParser(prog="atr launch", description="Run an atr_ros XML launch file "
                                "(launch/*.launch.xml) with the project's process group: the subset of the "
                                "ROS 2 launch XML front-end that `ros2 launch` also reads; anything else is "
                                "refused by name.",
                                epilog="supported tags: " + ", ".join(t for t in TAGS if t != "push_ros_namespace")
                                + "; substitutions: " + ", ".join(f"$({n})" for n in SUBSTITUTIONS)
                                + "; if/unless on every action; only atr_ros's executables run.")
    p.add_argument("file", help="launch file (a path, or the name of one in atr_ros's launch/ folder)")
    p.add_argument("arguments", nargs="*", metavar="NAME:=VALUE", help="launch arguments")
    p.add_argument("--show-args", "-s", action="store_true", help="print the arguments the file declares and exit")
    p.add_argument("--print", dest="print_only", action="store_true",
                   help="print the processes the file starts, with their command lines, and exit")
    p.add_argument("--log-dir", metavar="DIR", help="where each process' output goes, DIR/NAME.log "
                   "(default: $ROS_LOG_DIR or ~/.ros/log, in a folder atr_launch_<time>)")
    args = p.parse_args(argv)
    given = {}
    for a in args.arguments:
        if ":=" not in a:
            p.error(f"launch argument '{a}' is not NAME:=VALUE")
        k, v = a.split(":=", 1)
        given[k] = v
    return args, given


def resolve_file(name: str) -> str:
    if os.path.exists(name) or os.sep in name:
        return name
    from atr_ros.paths import share_dir
    return os.path.join(share_dir(), "launch", name)


def main(argv: list[str]) -> int:
    args, given = parse_args(argv)
    path = resolve_file(args.file)
    try:
        launch = load_launch(path, given)
    except LaunchError as e:
        print(f"atr launch: {e}", file=sys.stderr)
        return 2
    if args.show_args:
        for name, (default, text) in launch.declared.items():
            print(f"{name}: {text}\n    (default: {default!r})" if default is not None else f"{name}: {text}\n    (required)")
        return 0
    if args.print_only:
        for spec in launch.processes:
            changed = {k: v for k, v in spec.env.items() if os.environ.get(k) != v}
            envs = " ".join(f"{k}={shlex.quote(v)}" for k, v in sorted(changed.items()))
            print(f"{spec.name}: {(envs + ' ') if envs else ''}{shlex.join(spec.argv)}")
        return 0
    return run(launch, args.log_dir)


def run(launch: Launch, log_dir: str | None) -> int:
    from atr_ros.outputs import StopFlag
    from atr_ros.tools.procs import ProcessGroup
    if log_dir is None:
        base = os.environ.get("ROS_LOG_DIR") or os.path.join(os.path.expanduser("~"), ".ros", "log")
        log_dir = os.path.join(base, time.strftime("atr_launch_%Y%m%d-%H%M%S"))
    stop = StopFlag()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    followers, done = [], threading.Event()
    try:
        with ProcessGroup(log_dir) as procs:
            for spec in launch.processes:
                procs.start(spec.name, spec.argv, env=spec.env, cwd=spec.cwd)
                print(f"[atr launch] started {spec.name} (pid {procs.procs[spec.name].popen.pid}): "
                      f"{shlex.join(spec.argv)}", flush=True)
                if spec.screen:
                    t = threading.Thread(target=_follow, args=(str(procs.procs[spec.name].log), spec.name, done),
                                         daemon=True)
                    t.start()
                    followers.append(t)
            print(f"[atr launch] logs in {log_dir}", flush=True)
            running = dict(procs.procs)
            codes: dict[str, int] = {}
            while running and not stop.is_set():
                for name, proc in list(running.items()):
                    if not proc.alive():
                        codes[name] = proc.popen.returncode
                        print(f"[atr launch] {name} exited with status {codes[name]}", flush=True)
                        del running[name]
                stop.wait(0.1)
            if stop.is_set():
                # all at once, as a Ctrl-C in the terminal of `ros2 launch` reaches them all
                print("[atr launch] stopping", flush=True)
                for name in running:
                    procs.kill(name, signal.SIGINT)
                end = time.monotonic() + STOP_TIMEOUT_S
                while time.monotonic() < end and any(p.alive() for p in running.values()):
                    time.sleep(0.05)
                for name in running:
                    codes[name] = procs.stop(name, timeout=1.0)    # SIGTERM, SIGKILL for a straggler
                    print(f"[atr launch] {name} stopped (status {codes[name]})", flush=True)
        return 0 if all(c == 0 for c in codes.values()) else 1
    finally:
        done.set()
        for t in followers:
            t.join(2.0)
        for s, h in old.items():
            signal.signal(s, h)
