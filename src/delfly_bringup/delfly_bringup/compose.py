"""One process per vehicle, still separate nodes: `delfly launch GRAPH --compose`.

A graph runs each node in a process of its own. Composed, the simulator, histogram,
proximity, learner and avoidance nodes of one namespace (one vehicle) run in one process,
`composed_nodes`, on one executor (delfly_runtime.entry.run_nodes): each node keeps its
name, namespace, parameters (params files, inline values, `--set`), remappings, services
and diagnostics, so the ROS graph seen from outside is the same, and a callback that
raises is still counted for its own node and ends nothing. What changes:

- the images, histograms and estimates go straight from node to node inside the process
  (beside their DDS copies, which other processes still see: delfly_runtime.local), so the
  hot path image -> histogram -> estimate -> command does not cross DDS;
- one Python interpreter, one DDS participant and one executor per vehicle instead of five,
  which is what lets a ground station carry more vehicles (bench/bench_vehicles.py
  --modes composed): fewer processes to schedule, and fewer DDS participants to discover
  (localhost discovery finds only the first 32 or so participants of a host, which is where
  the separate layout failed, at 7-8 vehicles);
- the process is one unit for the launcher: required when any of its nodes is; respawned
  (the whole vehicle, from the learner's autosave and the saved dictionary; a composed
  simulator starts its flight again) when any is respawned and none ends the graph; ending
  the graph when one of them does (a simulator's max_sim_time); its log is
  `<process>.log`, one for all its nodes.

The bridges and the replay node stay processes of their own, as does every node a graph
names outside these five. The composition happens after `--set` is applied, under the
original process names.
"""

from __future__ import annotations

from dataclasses import replace

from delfly_bringup.errors import GraphError
from delfly_bringup.graph import Graph, ProcessSpec
from delfly_bringup.packages import executable_path

# (package, executable) -> the module whose ENTRY (delfly_runtime.entry.NodeEntry) runs it.
COMPOSABLE = {
    ('delfly_sim_bridge', 'sim_node'): 'delfly_sim_bridge.sim_node',
    ('delfly_ssl_learner', 'histogram_node'): 'delfly_ssl_learner.histogram_node',
    ('delfly_ssl_learner', 'proximity_node'): 'delfly_ssl_learner.proximity_node',
    ('delfly_ssl_learner', 'learner_node'): 'delfly_ssl_learner.learner_node',
    ('delfly_ssl_learner', 'avoidance_node'): 'delfly_ssl_learner.avoidance_node',
}
CONTAINER = ('delfly_bringup', 'composed_nodes')
NODE_FLAG = '--node'


def composable(spec: ProcessSpec) -> bool:
    """A ROS node the container can run (the simulator or one of the learning nodes)."""
    return spec.is_ros_node and (spec.package, spec.executable) in COMPOSABLE


def composed_name(namespace: str) -> str:
    """The process name of a namespace's composed nodes: `vehicle`, `delfly1_vehicle`."""
    parts = [part for part in namespace.strip('/').split('/') if part]
    return '_'.join([*parts, 'vehicle'])


def compose_graph(graph: Graph) -> Graph:
    """The graph with each namespace's composable nodes (two or more) in one process,
    placed where the first of them was; every other process as it was."""
    groups: dict[str, list[ProcessSpec]] = {}
    for spec in graph.processes:
        if composable(spec):
            groups.setdefault(spec.namespace, []).append(spec)
    groups = {namespace: specs for namespace, specs in groups.items() if len(specs) > 1}
    if not groups:
        return graph
    names = {spec.name for spec in graph.processes}
    processes: list[ProcessSpec] = []
    for spec in graph.processes:
        members = groups.get(spec.namespace) if composable(spec) else None
        if members is None:
            processes.append(spec)
        elif spec is members[0]:
            name = composed_name(spec.namespace)
            if name in names:
                raise GraphError(
                    str(graph.source),
                    [f'--compose: the graph has a process named {name!r} already'],
                )
            processes.append(_container(name, members))
    return replace(graph, processes=processes)


def _container(name: str, members: list[ProcessSpec]) -> ProcessSpec:
    ends = any(member.shutdown_on_exit for member in members)
    respawning = [member for member in members if member.respawn] if not ends else []
    envs: dict[str, str] = {}
    for member in members:
        envs.update(member.env)
    cwds = {member.cwd for member in members}
    return ProcessSpec(
        name=name,
        command=[str(executable_path(*CONTAINER))],
        is_ros_node=True,
        namespace=members[0].namespace,
        required=any(member.required for member in members),
        respawn=bool(respawning),
        respawn_delay=max((m.respawn_delay for m in respawning), default=1.0),
        respawn_max=max((m.respawn_max for m in respawning), default=3),
        shutdown_on_exit=ends,
        env=envs,
        cwd=cwds.pop() if len(cwds) == 1 else None,
        package=CONTAINER[0],
        executable=CONTAINER[1],
        members=list(members),
    )


def member_arguments(module: str, node_arguments: list[str]) -> list[str]:
    """One node's part of the container's command line."""
    return [NODE_FLAG, module, *node_arguments]


def parse_members(argv: list[str]) -> list[tuple[str, list[str]]]:
    """`--node MODULE ARGS... --node MODULE ARGS...` -> [(module, args)] (ValueError when
    the line is not of that form)."""
    if not argv or argv[0] != NODE_FLAG:
        raise ValueError(f'expected {NODE_FLAG} MODULE [--ros-args ...] ..., got {argv[:1]}')
    members: list[tuple[str, list[str]]] = []
    for word in argv:
        if word == NODE_FLAG:
            members.append(('', []))
        elif not members[-1][0]:
            members[-1] = (word, [])
        else:
            members[-1][1].append(word)
    if any(not module for module, _ in members):
        raise ValueError(f'{NODE_FLAG} needs a module')
    return members
