//! Free text: sentences of words drawn from a lexicon of common English words. The grammar of
//! `corpus` has 104 phrases, so every phoneme sequence it speaks recurs; word sequences give the
//! audio encoder and the diffusion model the co-articulation of speech they have never heard.
//! They are not grammatical, only pronounceable: what the models learn from is their phonemes.

use facetalk_tensor::SeededRng;

/// Words of connected speech (articles, pronouns, prepositions, auxiliaries), about a third of
/// the words drawn, as in running English.
const FUNCTION_WORDS: &str = "
    the a an of to in on at for with from by about into over under after before between
    and or but so if than then because while and is are was were be been has have had do
    does did will would can could should must may might I you he she it we they me him her
    us them my your his its our their this that these those there here what which who when
    where why how not no all some any each every both few more most other such only own same
";

/// Content words chosen for phonetic spread: every English consonant in onsets, codas and
/// clusters (th, sh, ch, j, ng, zh, str, spl), every vowel and diphthong, one to four syllables.
const CONTENT_WORDS: &str = "
    people water thought children mother father brother sister family friend neighbour village
    city country river mountain forest garden kitchen window doctor teacher student farmer
    engine machine number question answer problem reason season measure treasure pleasure
    vision television decision usual casual beige garage genre leisure azure
    think thank throw three thunder thirsty birthday nothing healthy earth north south mouth
    month truth both with weather feather rather other together breathe smooth clothing
    ship shop shoe shadow shoulder shiny sugar sure ocean nation fashion wish fresh push brush
    chair cheese chicken church chocolate choose teach reach watch catch kitchen picture future
    jump judge juice giant general jacket joke journey large bridge edge orange engine
    sing song ring long strong young tongue finger hunger single angle thinking morning evening
    street string strange stream strike splash split spring spread spray scream script square
    squeeze quick quiet queen question twelve twenty twist dwell swim swing sweet sleep slow
    glass glow green grass grow great grey crowd crack cry cream clock clean cloud class
    black blue blood blame bread break bring brown price prize proud press plan plate play
    flat floor flower fly fruit free friday frog front travel trouble tree tribe true drum
    dream dress drink drive dry draw drop snow snake sneeze smile small smell smoke stone
    stand stop storm story spoon speak spend spot scale skin sky school desk mask task risk
    lamp camp help milk silk belt salt world field child cold gold hold told build wild
    hand land sand wind kind mind find round sound ground friend second third word heard
    apple orange banana lemon melon pepper tomato potato carrot onion garlic butter honey
    rabbit tiger lion monkey donkey turtle eagle parrot spider beetle lizard dolphin whale
    red yellow purple silver golden dark bright heavy empty narrow wide deep shallow soft
    rough sharp tender gentle careful wonderful terrible possible simple little middle
    happy angry hungry sleepy lazy busy easy funny pretty ugly lucky early yearly daily
    walk talk run jump climb crawl fall call carry hurry marry worry borrow follow swallow
    listen whisper murmur wonder answer gather scatter shatter flatter matter ladder letter
    remember november december yesterday tomorrow tonight today monday tuesday wednesday
    thursday saturday sunday january april august october summer winter autumn
    beautiful delicious mysterious enormous nervous famous curious serious various previous
    computer telephone camera radio piano guitar violin trumpet drummer singer dancer
    painter writer reader driver player worker builder keeper walker sailor soldier tailor
    voice noise choice point joint coin boil oil toy boy enjoy employ royal loyal
    house mouse cow now how town brown down crown flower tower power hour our shower
    time light night right white bite kite line mine nine wine fire tire wire buy
    day way say play stay gray rain train brain chain plain paint saint wait eight
    go no so show know slow boat coat road toad home stone phone bone hope rope
    food mood moon soon spoon noon blue true shoe two few view new knew huge cute
    book cook look took good wood foot put full pull could should would woman wolf
    car far star hard yard park dark art heart march arm farm harm calm palm father
    bird word girl world work worm earth learn turn burn nurse purse first thirst
    bed red head said bread friend ten pen hen men when then spend lend end bend
    cat hat bat mat that back pack black snack happy family magic valley
    cup up pup cut but nut sun run fun gun mud love above glove money honey
    sit hit bit fit kid lid big dig pig fish dish wish miss kiss this pin win
    hot pot lot not dog log fog frog top stop shop box fox rock sock clock
    feet meet street sheet sea tea tree free key knee cheese breeze please
    air hair chair care dare fair pair stair where wear bear pear there square
    ear near dear fear clear year beer deer here cheer tear
    measure azure usual visual vision version occasion explosion television
    zero zebra zone zoo lazy crazy dozen prize size rose nose hose cosy busy
    velvet vivid village valley van vest voice vote wave cave drive five give live
    often office coffee offer effort fifty fifteen fever favour fever vivid beehive
    whether whale wheel while white whip whistle wolf wood wool window winter wagon
    yes yellow yogurt young youth yard yawn year yesterday yacht
    hello holiday hospital hundred husband hollow horizon human humour history
    kangaroo kettle kidney kingdom kitten knuckle knock known knife
    lullaby ladder lantern laughter lemonade liberty lily little lovely lunch
    nephew nickel nimble noodle normal notebook number nutmeg
    oatmeal october olive opera orbit oyster
    pebble pepper picnic pillow pocket puzzle pumpkin puppet purple
    rhubarb rhythm ribbon riddle rocket rubber ruby
    tadpole teapot thimble thistle ticket timber tissue toffee trumpet tunnel
    umbrella uncle under universe upper urban
    acorn adventure airport alphabet anchor ankle arrow athlete avocado
    badger bagel balcony bandage barrel basket blanket blossom bottle bucket
    cabbage candle canyon caramel castle cathedral cedar cellar cherry chimney
    dragon dragonfly dungeon dusty dwarf eagle echo elbow elephant envelope
    feather festival fiddle flannel forehead fortune fountain freckle frozen
";

/// The lexicon: function words and content words, each word once in one of the two lists.
pub fn words() -> (Vec<&'static str>, Vec<&'static str>) {
    let mut seen = std::collections::HashSet::new();
    let mut distinct = |text: &'static str| {
        text.split_whitespace()
            .filter(|w| seen.insert(*w))
            .collect::<Vec<_>>()
    };
    let function = distinct(FUNCTION_WORDS);
    (function, distinct(CONTENT_WORDS))
}

/// Shortest and longest free-text sentence, in words.
pub const WORDS_PER_SENTENCE: std::ops::RangeInclusive<usize> = 5..=10;

/// `count` distinct free-text sentences from `seed`: 5-10 words, a third of them function
/// words, capitalised and ending in a full stop.
pub fn free_sentences(count: usize, seed: u64) -> Vec<String> {
    let (function, content) = words();
    let mut rng = SeededRng::new(seed ^ 0x6c65_7869_636f_6e00);
    let mut pick = |n: usize| (rng.next_u64() % n as u64) as usize;
    let span = WORDS_PER_SENTENCE.end() - WORDS_PER_SENTENCE.start() + 1;
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        let length = WORDS_PER_SENTENCE.start() + pick(span);
        let mut sentence: Vec<&str> = Vec::with_capacity(length);
        for _ in 0..length {
            let word = if pick(3) == 0 {
                function[pick(function.len())]
            } else {
                content[pick(content.len())]
            };
            sentence.push(word);
        }
        let mut text = sentence.join(" ");
        if let Some(first) = text.get(..1) {
            text = first.to_uppercase() + &text[1..];
        }
        text.push('.');
        if seen.insert(text.clone()) {
            out.push(text);
        }
    }
    out
}
