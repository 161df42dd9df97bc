import json
import re

import pytest

from spacetools.agent.prompts import has_examples
from spacetools.policy import BaseCorpus, probe
from spacetools.policy.base_corpus import (
    COMPARE_TASKS,
    COPY_TASKS,
    DEFAULT_TASK_WEIGHTS,
    TASKS,
    TOOL_TASKS,
    TOY_TOOLS,
    CorpusItem,
    evaluate_expression,
    in_prompt_layout,
    extract_answer,
    format_is_valid,
    is_held_out,
)


def test_stream_is_deterministic_and_seed_dependent():
    first = [item.to_dict() for item in BaseCorpus(seed=7).items(200)]
    assert first == [item.to_dict() for item in BaseCorpus(seed=7).items(200)]
    assert first != [item.to_dict() for item in BaseCorpus(seed=8).items(200)]


def _text(content) -> str:
    """A message's text (a question after a picture is a list of parts)."""
    return content if isinstance(content, str) else " ".join(p["text"] for p in content if p["type"] == "text")


def test_probe_split_is_disjoint_from_training_items():
    train_prompts = {_text(item.messages[-2]["content"] if not item.uses_tools else item.messages[1]["content"])
                     for item in BaseCorpus(seed=0).items(5000)}
    probe_items = list(BaseCorpus(seed=0, split="probe").items(200))
    assert all(is_held_out(item) for item in probe_items)
    assert not any(_text(item.prompt_messages()[-1]["content"]) in train_prompts for item in probe_items)


def test_every_task_appears_and_every_assistant_turn_is_well_formed():
    items = list(BaseCorpus(seed=1).items(3000))
    assert {item.task for item in items} == set(DEFAULT_TASK_WEIGHTS) == set(TASKS)
    for item in items:
        assistants = [m for m in item.messages if m["role"] == "assistant"]
        final = assistants[-1]["content"]
        assert extract_answer(final) == item.answer
        assert format_is_valid(final)
        for turn in assistants[:-1]:
            call = turn["tool_calls"][0]["function"]
            text = f'{turn["content"]}\n<tool_call>\n{json.dumps(call)}\n</tool_call>'
            # a turn that is context, not a target, is a mistake the next turn recovers from
            assert format_is_valid(text, item.known_tools) == turn.get("train", True), text


def test_tool_traces_execute_the_toy_tools_for_real():
    items = BaseCorpus(seed=2).items_of(("tool_chain", "tool_error_expression", "tool_error_busy"), 60)
    for item in items:
        variables = {}
        for message in item.messages:
            if message["role"] != "tool" or message["content"].startswith("Error"):
                continue
            name, value = re.fullmatch(r"\$(r\d+) = (.+)", message["content"]).groups()
            variables[name] = float(value)
        calls = [m["tool_calls"][0]["function"]["arguments"]["expression"] for m in item.messages if m.get("tool_calls")]
        assert float(item.answer) == pytest.approx(evaluate_expression(calls[-1], variables), abs=1e-3)
    errors = [m["content"] for i in items if i.task != "tool_chain" for m in i.messages if m["role"] == "tool"]
    assert any(e.startswith("Error: invalid expression") for e in errors)
    assert any(e == "Error: tool busy, try again" for e in errors)


def test_comparison_answers_are_right():
    for item in BaseCorpus(seed=3).items_of(COMPARE_TASKS, 300):
        question = item.messages[0]["content"]
        a, b = re.findall(r"\d+(?:\.\d+)?", question)[:2]
        if item.task == "compare":
            wants_larger = any(w in question for w in ("larger", "greater", "bigger"))
            assert float(item.answer) == (max if wants_larger else min)(float(a), float(b))
        else:
            greater = "greater than" in question
            assert item.answer == ("yes" if (float(a) > float(b)) == greater else "no")
        # the scratchpad restates the pair in question order and only then decides the sign
        think = re.search(r"<think>(.*?)</think>", item.messages[-1]["content"]).group(1)
        assert think == f"{a} {'>' if float(a) > float(b) else '<'} {b}"


def test_name_copies_come_from_the_question_and_cover_the_scene_catalog():
    from spacetools.policy.base_corpus import scene_vocabulary
    from spacetools.scenes.catalog import CATALOG, COLOURS

    names, colours = scene_vocabulary()
    assert set(CATALOG) | {"bin"} == set(names) and set(colours) == set(COLOURS)
    items = BaseCorpus(seed=4).items_of(("copy_names",), 300)
    forms = {"bare": 0, "quoted": 0, "json": 0}
    for item in items:
        question = item.messages[0]["content"]
        if item.answer.startswith("{"):
            target, forms["json"] = json.loads(item.answer)["obj_name"], forms["json"] + 1
        elif item.answer.startswith('"'):
            target, forms["quoted"] = item.answer.strip('"'), forms["quoted"] + 1
        else:
            target, forms["bare"] = item.answer, forms["bare"] + 1
        assert target in question, (question, item.answer)
        sentence = question.rsplit(" Quote", 1)[0].rsplit(" Give", 1)[0]
        if "second object" in question:  # every template ends with its second object
            assert sentence[:-1].endswith(" " + target), (question, item.answer)
        elif "first object" in question:
            assert f"the {target} " in sentence, (question, item.answer)
    assert all(count > 30 for count in forms.values()), forms
    assert {w for i in items for w in i.answer.replace('"', " ").split()} & set(names) == set(names)


def test_questions_in_the_prompt_layout_keep_their_answers_and_tool_items_stay_bare():
    prompts = ("# Tools\n<tools>\npoint1.detect_one\n</tools>", "Answer directly.")
    plain = list(BaseCorpus(seed=4).items(400))
    laid_out = list(BaseCorpus(seed=4, system_prompts=prompts, context_rate=1.0, context_turns=3).items(400))
    layout = [i for i in laid_out if i.task == "in_prompt"]
    assert len(layout) > 250 and all(i.uses_tools for i in laid_out if i.task != "in_prompt")
    turns = []
    for item in layout:
        system, user, *rest = item.messages
        assert system == {"role": "system", "content": system["content"]} and system["content"] in prompts
        assert [c["type"] for c in user["content"]] == ["image", "text"] and user["content"][0]["image"].size == (128, 128)
        answers = [extract_answer(m["content"]) for m in [user, *rest] if m["role"] == "assistant"]
        assert answers == item.meta["answers"] and answers[0] == item.answer
        assert all(not is_held_out(CorpusItem(t, [{"role": "user", "content": m["content"]}]))
                   for t, m in zip(item.meta["tasks"], [m for m in rest if m["role"] == "user"]))
        turns.append(len(item.meta["tasks"]))
    assert set(turns) == {1, 2, 3} and {i.messages[0]["content"] for i in layout} == set(prompts)
    assert [i.to_dict() for i in BaseCorpus(seed=4, system_prompts=prompts).items(50)] == [
        i.to_dict() for i in plain[:50]]  # context_rate 0: the same stream as without prompts
    with pytest.raises(ValueError, match="system prompts"):
        BaseCorpus(context_rate=0.2)
    with pytest.raises(ValueError, match="tools"):
        in_prompt_layout([next(i for i in plain if i.uses_tools)], "x")


def test_only_tool_example_items_hold_a_picture_and_unknown_tasks_are_rejected():
    # without the layout (context_rate 0), a picture is only in tool_example (and its retry after a wrong key),
    # before its question, as in phase 1
    with_picture = {i.task for i in BaseCorpus().items(600) if any(not isinstance(m["content"], str) for m in i.messages)}
    assert with_picture == {"tool_example", "tool_error_argument"}
    with pytest.raises(ValueError, match="unknown corpus task"):
        BaseCorpus(task_weights={"copy_spam": 1})


def test_probe_runs_on_a_tiny_model(tiny_policy):
    model, processor = tiny_policy
    report = probe(model, processor, n=3, max_new_tokens=12)
    assert report.num_items == 12  # copy, comparison, tool calls, and tool_example's answers after the responses
    for value in (report.copy_accuracy, report.comparison_accuracy, report.format_validity, report.tool_call_accuracy):
        assert 0.0 <= value <= 1.0
    assert report.copy_accuracy == 0.0  # an untrained model copies nothing
    assert {e["group"] for e in report.examples} == {"copy", "compare", "tool"}
    assert report.in_prompt_copy_accuracy is None
    assert report.tool_answer_accuracy == 0.0
    answers = {task for task in report.task_accuracy if task.startswith("tool_answer:")}
    assert answers and answers <= {"tool_answer:where", "tool_answer:whether", "tool_answer:relation"}
    assert probe(model, processor, n=2, max_new_tokens=4, tool_answers=False).tool_answer_accuracy is None


def test_probe_asks_name_copies_in_the_real_layout_given_system_prompts(tiny_policy):
    model, processor = tiny_policy
    report = probe(model, processor, n=3, max_new_tokens=8, system_prompts=["Think, then answer."])
    assert report.num_items == 15 and report.in_prompt_copy_accuracy == 0.0
    assert report.task_accuracy["copy_names_in_prompt"] == 0.0


def test_probe_groups_draw_only_their_tasks():
    corpus = BaseCorpus(seed=5, split="probe")
    assert {i.task for i in corpus.items_of(COPY_TASKS, 20)} <= set(COPY_TASKS)
    assert {i.task for i in corpus.items_of(TOOL_TASKS, 20)} <= set(TOOL_TASKS)


def test_tool_items_show_their_tools_by_name_as_later_stages_do_or_as_schemas():
    from spacetools.agent.prompts import BRIEF_INSTRUCTIONS
    from spacetools.policy.base_corpus import TOOL_TASKS
    from spacetools.policy.pretrain import PICTURE_TASKS
    from spacetools.policy.testing import tiny_policy

    _, processor = tiny_policy()
    tokenizer = processor.tokenizer
    toy_tasks = tuple(task for task in TOOL_TASKS if task not in PICTURE_TASKS)  # theirs are in their own prompt
    named = BaseCorpus(seed=5).items_of(toy_tasks, 60)
    schema = BaseCorpus(seed=5, tool_prompt="schema").items_of(toy_tasks, 60)
    for by_name, by_schema in zip(named, schema):
        # the same conversation; only the way its tools are shown differs
        assert [m for m in by_name.messages if m["role"] != "system"] == [
            m for m in by_schema.messages if m["role"] != "system"]
        system = by_name.messages[0]["content"]
        assert by_name.tools is None and by_name.uses_tools and by_name.known_tools == TOY_TOOLS
        assert system.startswith(BRIEF_INSTRUCTIONS) and "<tools>\ncalculator\ndefine\n</tools>" in system
        assert by_schema.tools == TOY_TOOLS
    rendered = tokenizer.apply_chat_template(named[0].messages, tokenize=False)
    assert '"parameters"' not in rendered and "<tool_call>" in rendered
    lengths = [len(tokenizer.apply_chat_template(i.messages, tools=i.tools, tokenize=True, return_dict=True)["input_ids"])
               for i in (named + schema)]
    assert sum(lengths[:60]) < 0.8 * sum(lengths[60:])  # the schemas are most of a toy-tool item
    with pytest.raises(ValueError, match="tool_prompt"):
        BaseCorpus(tool_prompt="json")


def test_example_items_teach_a_tool_known_only_from_the_in_prompt_example():
    from spacetools.policy.base_corpus import EXAMPLES_PER_ITEM
    from spacetools.tools.pointing import detection_response

    items = BaseCorpus(seed=6).items_of(("tool_example",), 200)
    # composed names: far too many to learn as a set (the base must copy them out of the example)
    assert len({i.expected_call["name"] for i in items}) > 100
    assert {len(i.messages[2]["tool_calls"]) for i in items} == {1, 2}  # one or two objects asked
    assert {"image" in i.expected_call["arguments"] for i in items} == {True, False}
    for item in items:
        system, (image, text) = item.messages[0]["content"], item.messages[1]["content"]
        question = text["text"]
        assert image["type"] == "image" and image["image"].size == (128, 128)  # phase 1's layout: a picture first
        listed = system.split("<tools>\n")[1].split("\n</tools>")[0].split("\n")
        assert 2 <= len(listed) <= 4 and item.expected_call["name"] in listed
        for call in (c["function"] for c in item.messages[2]["tool_calls"]):
            argument, asked = next((k, v) for k, v in call["arguments"].items() if k != "image")
            # the tool and its argument are shown only in the example; the object only in the question
            assert f'"name": "{call["name"]}"' in system and f'"{argument}": ' in system
            assert call["name"] not in question and asked in question and f'"{argument}": "{asked}"' not in system
            text = f'<think>x</think>\n<tool_call>\n{json.dumps(call)}\n</tool_call>'
            assert format_is_valid(text, item.known_tools) and not format_is_valid(text, TOY_TOOLS)
        tool_messages = [m["content"] for m in item.messages if m["role"] == "tool"]
        # each response is the served pointer's whole text, with its overlay (the question's picture stands in)
        assert all(c[1]["type"] == "image" and c[1]["image"] is image["image"] for c in tool_messages)
        responses = [c[0]["text"] for c in tool_messages]
        found = [re.fullmatch(r"Detected '(.+)' at \((\d\.\d{3}), (\d\.\d{3})\) \(confidence ([\d.]+)\)\.\n"
                              r"Stored variables: \$\w+ \(\(([\d.]+), ([\d.]+)\)\)\.\nReturned image index: (\d)\.", r)
                 for r in responses]
        for index, (response, match, call) in enumerate(zip(responses, found, item.messages[2]["tool_calls"]), 1):
            asked = next(v for k, v in call["function"]["arguments"].items() if k != "image")
            exact = (float(match.group(5)), float(match.group(6))) if match else None
            confidence = float(match.group(4)) if match else 0.9
            assert response == detection_response(asked, exact, confidence, index)
            assert not match or (match.group(2), match.group(3)) == tuple(f"{v:.3f}" for v in exact)
        points = [(float(m.group(2)), float(m.group(3))) if m else None for m in found]
        form = item.meta["form"]
        if form == "whether":  # yes only when every object was found
            assert (item.answer == "yes") == all(points)
        elif form == "where":  # the answer is the points the tool gave, as its text writes them
            assert item.answer == ", ".join(f"({m.group(2)}, {m.group(3)})" for m in found)
        else:  # which of two is further along an axis, read off the two points
            first, second = [c["function"]["arguments"] for c in item.messages[2]["tool_calls"]]
            axis = 0 if "left" in question or "right" in question else 1
            low = points[0][axis] < points[1][axis]
            want_low = any(word in question for word in ("further left", "nearer the top"))
            if question.startswith("Which"):
                assert item.answer == (first if low == want_low else second)[argument]
            else:
                assert item.answer == ("yes" if low == want_low else "no")
    # phase 1's layout: one or two numbered examples under the examples heading, all with the tool that is called
    low, high = EXAMPLES_PER_ITEM
    assert {i.messages[0]["content"].count("\n## Example ") for i in items} == set(range(low, high + 1))
    assert all(has_examples(i.messages[0]["content"]) for i in items)
    assert {i.meta["form"] for i in items} == {"where", "whether", "relation"}
    assert {i.answer in ("yes", "no") for i in items if i.meta["form"] == "relation"} == {True, False}
    forms = {(i.meta["form"], i.messages[0]["content"].split("## Example 1: ")[1].split("\n")[0]) for i in items}
    assert len(forms) == 9  # every question form after every form of first example


def test_example_tools_take_parts_of_the_served_names_as_often_as_asked():
    from spacetools.policy.base_corpus import EXAMPLE_TOOL_PREFIXES, EXAMPLE_TOOL_VERBS, tool_name_words

    served = ["point1.detect_all", "point2.detect_all", "sam2.segment_from_point", "depth_estimator.estimate_depth"]
    prefixes, verbs = tool_name_words(served)
    assert prefixes == ("depth_estimator", "point", "sam") and verbs == ("detect_all", "estimate_depth",
                                                                          "segment_from_point")

    def parts(rate):
        items = BaseCorpus(seed=4, task_weights={"tool_example": 1}, tool_names=served,
                           served_tool_words=rate).items(300)
        split = [re.fullmatch(r"(.+?)\d?\.(.+)", i.expected_call["name"]).groups() for i in items]
        return ([prefix in prefixes for prefix, _ in split], [verb in verbs for _, verb in split],
                {prefix for prefix, _ in split} | {verb for _, verb in split})

    own_prefixes, own_verbs, words = parts(0.0)
    assert not any(own_prefixes) and not any(own_verbs) and words <= set(EXAMPLE_TOOL_PREFIXES + EXAMPLE_TOOL_VERBS)
    served_prefixes, served_verbs, _ = parts(0.3)
    assert 0.2 < sum(served_prefixes) / 300 < 0.4 and 0.2 < sum(served_verbs) / 300 < 0.4
    all_prefixes, all_verbs, words = parts(1.0)
    assert all(all_prefixes) and all(all_verbs) and words == set(prefixes + verbs)
    # without names the option does nothing; the other tasks do not depend on it
    assert [i.messages[0]["content"] for i in BaseCorpus(seed=4, served_tool_words=1.0).items(40)] == [
        i.messages[0]["content"] for i in BaseCorpus(seed=4).items(40)]


def test_aligned_scratchpad_compares_column_by_column_up_to_the_first_difference():
    tasks = ("compare", "compare_yes_no", "compare_named")
    items = BaseCorpus(seed=5, compare_scratchpad="aligned").items_of(tasks, 300)
    lengths, verdicts = set(), set()
    for item in items:
        question = item.messages[0]["content"]
        a, b = re.findall(r"\d+(?:\.\d+)?", question)[:2]
        think = re.search(r"<think>(.*?)</think>", item.messages[-1]["content"]).group(1)
        left, right, marks, asked, verdict = re.fullmatch(r"(\S+) vs (\S+): ([=<> ]+), asked ([<>]): (\w+)",
                                                          think).groups()
        assert (float(left), float(right)) == (float(a), float(b))  # the padded forms keep the values, in order
        assert len(left) == len(right) == 7 and left[3] == right[3] == "."
        marks = marks.split()
        column = len(marks) - 1  # the last mark is the first column where the digits differ
        assert marks[:-1] == ["="] * column and left[:column] == right[:column]
        assert marks[-1] == ("<" if left[column] < right[column] else ">") == ("<" if float(a) < float(b) else ">")
        wants_larger = any(w in question for w in ("larger", "greater", "bigger", "farther", "taller", "wider"))
        assert asked == (">" if wants_larger else "<")
        if item.task == "compare_yes_no":
            assert verdict == item.answer
        elif item.task == "compare":
            assert item.answer == (a if verdict == "first" else b)
        else:
            first, second = re.match(r"The (.+?) has .+ and the (.+?) has", question).groups()
            assert item.answer == (first if verdict == "first" else second)
        lengths.add(len(marks))
        verdicts.add(verdict)
    assert len(lengths) >= 4 and verdicts == {"first", "second", "yes", "no"}


def test_compare_scratchpad_is_checked():
    from spacetools.policy.base_config import BaseModelConfig

    with pytest.raises(ValueError, match="compare_scratchpad"):
        BaseCorpus(compare_scratchpad="digits")
    with pytest.raises(ValueError, match="compare_scratchpad"):
        BaseModelConfig.from_dict({"compare_scratchpad": "digits"})
    default = BaseCorpus(seed=5).items_of(("compare",), 20)
    assert all(" vs " not in item.messages[-1]["content"] for item in default)


def test_argument_retries_copy_the_key_the_served_error_names():
    from spacetools.agent.parsing import parse_turn
    from spacetools.toolshed.config import method_specs

    served = {spec.name: spec for spec in method_specs("configs/tools/default.yaml", ["point1"])}
    items = BaseCorpus(seed=8).items_of(("tool_error_argument",), 200)
    checked = 0
    for item in items:
        wrong_turn, retry = [m for m in item.messages if m.get("tool_calls")]
        assert wrong_turn.get("train") is False and "train" not in retry  # the mistake is context, not a target
        errors = [m["content"] for m in item.messages if m["role"] == "tool" and isinstance(m["content"], str)]
        assert len(errors) == len(wrong_turn["tool_calls"]) == len(retry["tool_calls"])
        for error, bad, good in zip(errors, wrong_turn["tool_calls"], retry["tool_calls"]):
            bad, good = bad["function"], good["function"]
            key = next(k for k in good["arguments"] if k != "image")
            wrong = next(k for k in bad["arguments"] if k != "image")
            assert wrong != key and bad["arguments"][wrong] == good["arguments"][key]
            assert f"missing required argument '{key}'" in error and f"unexpected argument(s) '{wrong}'" in error
            if key == "obj_name" and "image" in good["arguments"]:  # the served pointer's signature: its very error
                call = json.dumps({"name": "point1.detect_one", "arguments": bad["arguments"]})
                (parsed,) = parse_turn(f"<tool_call>{call}</tool_call>", list(served.values())).calls
                assert error == "Error: " + parsed.error.replace("point1.detect_one", bad["name"])
                checked += 1
        # the probe asks for the retry: the wrong turn and its errors are the prompt
        prompt = item.prompt_messages()
        assert prompt[-1]["role"] == "tool" and prompt[-1]["content"].startswith("Error: bad arguments")
        assert item.messages[len(prompt)] is retry and item.expected_call == retry["tool_calls"][0]["function"]
    assert checked >= 5


def test_example_tools_take_the_served_pointers_key_as_often_as_asked():
    from spacetools.policy.base_corpus import EXAMPLE_TOOL_ARGUMENTS, served_argument_keys
    from spacetools.toolshed.config import method_specs

    specs = method_specs("configs/tools/default.yaml")
    # the pointers' object key; code_executor's string arguments (code, expression) belong to no image tool
    assert served_argument_keys(specs) == ("obj_name",)
    assert served_argument_keys([s for s in specs if not s.name.startswith("point")]) == ()

    def keys(rate):
        items = BaseCorpus(seed=4, task_weights={"tool_example": 1, "tool_error_argument": 1},
                           tool_arguments=("obj_label",), served_tool_words=rate).items(300)
        return [next(k for k in i.expected_call["arguments"] if k != "image") for i in items], items

    own, _ = keys(0.0)
    assert set(own) == set(EXAMPLE_TOOL_ARGUMENTS)
    some, items = keys(0.3)
    assert 0.2 < some.count("obj_label") / 300 < 0.4
    # the served key is shown in the examples as any other: the call still copies it from there
    assert all('"obj_label": ' in i.messages[0]["content"] for k, i in zip(some, items) if k == "obj_label")
    assert set(keys(1.0)[0]) == {"obj_label"}


def test_example_relations_reason_as_the_comparison_tasks_do():
    def relations(scratchpad):
        items = BaseCorpus(seed=6, compare_scratchpad=scratchpad).items_of(("tool_example",), 300)
        return [i for i in items if i.meta["form"] == "relation"]

    aligned = relations("aligned")
    verdicts = set()
    for item in aligned:
        think = re.search(r"<think>(.*?)</think>", item.messages[-1]["content"]).group(1)
        points = [tuple(map(float, p)) for p in re.findall(r"is at \((\d\.\d{3}), (\d\.\d{3})\)", think)]
        axis, left, right, marks, asked, verdict = re.search(
            r" ([xy]) (\S+) vs (\S+): ([=<> ]+), asked ([<>]): (.+)$", think).groups()
        column = 0 if axis == "x" else 1
        # the two points' coordinates along the asked axis, padded, in the question's order; the verdict is the answer
        assert (float(left), float(right)) == (points[0][column], points[1][column])
        assert marks.split()[-1] == ("<" if float(left) < float(right) else ">")
        assert verdict == item.answer
        verdicts.add(verdict in ("yes", "no"))
    assert verdicts == {True, False}  # yes/no questions, and which of two (a name)
    # the examples of a relation reason the same way; the sign form keeps `x a < b`
    assert any(" vs " in i.messages[0]["content"] for i in aligned)
    signs = [re.search(r"<think>(.*?)</think>", i.messages[-1]["content"]).group(1) for i in relations("sign")]
    assert signs and all(re.search(r"\. [xy] \d\.\d{3} [<>] \d\.\d{3}$", think) for think in signs)


def test_planned_relations_plan_the_comparison_where_they_call_and_follow_the_plan():
    items = BaseCorpus(seed=6, compare_scratchpad="planned").items_of(("tool_example",), 300)
    plans = {"relation": 0, "other": 0}
    for item in items:
        first = item.messages[2]["content"]
        plan = re.search(r"Then compare ([xy]), asked ([<>]), answer (a name|yes or no)\.</think>$", first)
        if item.meta["form"] != "relation":
            plans["other"] += plan is not None
            continue
        plans["relation"] += 1
        question = item.messages[1]["content"][-1]["text"]
        axis, asked, form = plan.groups()
        # the plan reads the question: its axis and direction, and whether it names a winner or says yes or no
        assert axis == ("x" if "left" in question or "right" in question else "y")
        assert asked == ("<" if "left" in question or "top" in question else ">")
        assert (form == "a name") == question.startswith("Which")
        final = re.search(r"<think>(.*?)</think>", item.messages[-1]["content"]).group(1)
        # after the responses the comparison copies the plan (the aligned scratchpad, column by column)
        compared = re.search(r" ([xy]) \d{3}\.\d{3} vs \d{3}\.\d{3}: [=<> ]+, asked ([<>]): (.+)$", final)
        assert compared.group(1, 2) == (axis, asked) and compared.group(3) == item.answer
    assert plans["relation"] > 20 and plans["other"] == 0
    # the comparison tasks compare as the aligned scratchpad does
    compare = BaseCorpus(seed=6, compare_scratchpad="planned").items_of(("compare",), 5)
    assert compare[0].messages == BaseCorpus(seed=6, compare_scratchpad="aligned").items_of(("compare",), 5)[0].messages


def test_axes_relations_compare_both_axes_then_copy_the_plan_and_pick_the_asked_sign():
    items = BaseCorpus(seed=6, compare_scratchpad="axes").items_of(("tool_example",), 300)
    relations = [i for i in items if i.meta["form"] == "relation"]
    assert len(relations) > 20
    for item in relations:
        question = item.messages[1]["content"][-1]["text"]
        plan = re.search(r"Then compare: (.+?) (Asked ([xy]) ([<>]), answer (a name|yes or no)\.)</think>$",
                         item.messages[2]["content"])
        copied, text, axis, asked, form = plan.groups()
        word = re.search(r"(further left|further right|nearer the top|nearer the bottom)", question).group(1)
        # the plan copies the question whole, then says what it asks and the answer's form
        assert copied == question
        assert axis == ("x" if "left" in word or "right" in word else "y")
        assert asked == ("<" if "left" in word or "top" in word else ">")
        assert (form == "a name") == question.startswith("Which")
        final = re.search(r"<think>(.*?)</think>", item.messages[-1]["content"]).group(1)
        points = [tuple(map(float, p)) for p in re.findall(r"\(([\d.]+), ([\d.]+)\)", final)[:2]]
        lines = re.search(r"x (\d{3}\.\d{3}) vs (\d{3}\.\d{3}): [=<> ]+ found x ([<>=])\. "
                          r"y (\d{3}\.\d{3}) vs (\d{3}\.\d{3}): [=<> ]+ found y ([<>=])\. ", final)
        # both axes, x then y, whatever the question asks; each line's sign is that of its two coordinates
        for (a, b, sign), index in ((lines.group(1, 2, 3), 0), (lines.group(4, 5, 6), 1)):
            assert (float(a), float(b)) == (points[0][index], points[1][index])
            assert sign == ("<" if float(a) < float(b) else ">" if float(a) > float(b) else "=")
        # then the plan's last sentence again, word for word, and the pick: the asked axis's found sign beside the asked sign
        tail = final[lines.end():]
        assert tail.startswith(text + " ")
        pick = re.fullmatch(r"found ([xy]) ([<>=]), asked ([xy]) ([<>]): (.+)", tail[len(text) + 1:])
        assert pick.group(1) == pick.group(3) == axis and pick.group(4) == asked
        assert pick.group(2) == lines.group(3 if axis == "x" else 6)
        assert pick.group(5) == item.answer and f"<answer>{item.answer}</answer>" in item.messages[-1]["content"]
    # the comparison tasks compare as the aligned scratchpad does
    axes = BaseCorpus(seed=6, compare_scratchpad="axes").items_of(("compare_named",), 5)
    assert axes[0].messages == BaseCorpus(seed=6, compare_scratchpad="aligned").items_of(("compare_named",), 5)[0].messages


def test_the_probe_continues_relations_after_the_models_own_plan():
    from spacetools.policy.base_corpus import own_first_think

    item = next(i for i in BaseCorpus(seed=6, compare_scratchpad="planned").items_of(("tool_example",), 40)
                if i.meta["form"] == "relation")
    mine = own_first_think(item, "I will call it. Then compare y, asked >, answer a name.")
    assert mine.messages[2]["content"] == "<think>I will call it. Then compare y, asked >, answer a name.</think>"
    # the calls, the responses and the reference answer stay; the original item is untouched
    assert mine.messages[2]["tool_calls"] == item.messages[2]["tool_calls"] and mine.messages[3:] == item.messages[3:]
    assert "Then compare" in item.messages[2]["content"] and own_first_think(item, None) is item


def test_example_items_can_be_asked_under_the_profiles_own_prompt_with_examples():
    from spacetools.agent.prompts import build_system_prompt
    from spacetools.policy.base_corpus import example_prompt_call

    prompt = build_system_prompt("tools", "<tools>\npoint1.detect_all\npoint1.detect_one\n</tools>", examples=True)
    assert example_prompt_call(prompt) == (["point1.detect_all", "point1.detect_one"], "point1.detect_one",
                                           "obj_name", True)
    weights = {"tool_example": 1, "tool_error_argument": 1}
    items = list(BaseCorpus(seed=3, task_weights=weights, example_prompts=[prompt], example_prompt_rate=0.5).items(200))
    served = [i for i in items if i.meta.get("served_prompt")]
    assert 0.35 < len(served) / 200 < 0.65 and {i.task for i in served} == set(weights)
    for item in served:
        # the profile's prompt as it is, and the call its examples show, on the question's objects
        assert item.messages[0]["content"] == prompt
        call = item.expected_call
        assert call["name"] == "point1.detect_one" and set(call["arguments"]) == {"image", "obj_name"}
        assert call["arguments"]["obj_name"] in item.messages[1]["content"][1]["text"]
        text = f'<think>x</think>\n<tool_call>\n{json.dumps(call)}\n</tool_call>'
        assert format_is_valid(text, item.known_tools)
        if item.task == "tool_error_argument":  # the retry follows the served wording's error about the key
            errors = [m["content"] for m in item.messages if m["role"] == "tool" and isinstance(m["content"], str)]
            assert errors and all("obj_name" in e for e in errors)
    unserved = BaseCorpus(seed=3, task_weights=weights, example_prompts=[prompt]).items(50)
    assert not any(i.meta.get("served_prompt") for i in unserved)
    with pytest.raises(ValueError, match="served_examples"):
        from spacetools.policy.base_config import BaseModelConfig

        BaseModelConfig(served_examples=2)


def test_framed_questions_wrap_the_asked_question_and_change_nothing_else():
    weights = {"tool_example": 1, "tool_error_argument": 1}
    assert not any(i.meta.get("framed") for i in BaseCorpus(seed=4, task_weights=weights).items(120))
    framed = [i for i in BaseCorpus(seed=4, task_weights=weights, question_frames=0.5).items(200)
              if i.meta.get("framed")]
    assert 60 < len(framed) < 140
    for item in framed:
        question = item.messages[1]["content"][-1]["text"]
        final = item.messages[-1]["content"]
        if item.answer in ("yes", "no"):  # the instruction after says yes or no, never twice
            assert question.count("Answer yes or no.") <= 1
        if item.meta["form"] == "whether":  # no opening says the objects are there before asking whether they are
            assert not question.startswith(("Consider the", "The image shows"))
        # the calls still name the objects as the question does, and the answer stays the tool's reading
        for call in item.messages[2]["tool_calls"] if item.task == "tool_example" else []:
            name = next(v for k, v in call["function"]["arguments"].items() if k != "image")
            assert name in question
        assert f"<answer>{item.answer}</answer>" in final
    assert any("\n" in i.messages[1]["content"][-1]["text"] for i in framed)
    # a question for points may end in a long instruction on their form, as the point tasks end: the objects the
    # calls name come before it
    from spacetools.policy.base_corpus import _FRAME_AFTER

    long_instructions = [text for text in _FRAME_AFTER["points"] if "[(x1, y1)]" in text]
    long_ends = [i for i in framed if i.meta["form"] == "where" and "[(x1, y1)]" in i.messages[1]["content"][-1]["text"]]
    assert long_ends and any(i.task == "tool_example" for i in long_ends)
    for item in long_ends:
        question = item.messages[1]["content"][-1]["text"]
        assert question.endswith(tuple(long_instructions))
        for call in item.messages[2]["tool_calls"] if item.task == "tool_example" else []:
            name = next(v for k, v in call["function"]["arguments"].items() if k != "image")
            assert question.index(name) < question.index("[(x1, y1)]")
    with pytest.raises(ValueError, match="question_frames"):
        BaseCorpus(question_frames=1.5)
